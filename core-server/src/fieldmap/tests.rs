//! The importer on a small hand-written OSM XML area (every class, damage, the sea) and on a
//! real extract (Niue, from osm-io 0.3.0's fixtures), and its refusals.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use xface_protocol::picture::grid::Cell;
use xface_protocol::picture::map::Map;
use xface_protocol::picture::terrain::Terrain;
use xface_protocol::scenario::ScenarioFile;

use super::cli::{ImportCli, parse_agents, parse_bbox};
use super::output::Agents;

/// About 330 m x 220 m near Sendai: a damaged apartment block, an intact house, a collapsed
/// school, a pond, a road along the south and the sea to the east (a coastline running north,
/// land on its left, i.e. to the west).
fn sample_xml() -> String {
    // Degrees per metre near 38.24 N.
    let (dlat, dlon) = (1.0 / 111_000.0, 1.0 / 87_300.0);
    let (lat0, lon0) = (38.2400, 140.9000);
    let pt = |x_m: f64, y_m: f64| (lat0 - y_m * dlat, lon0 + x_m * dlon);
    let mut nodes = String::new();
    let mut id = 0;
    let mut node = |x: f64, y: f64| {
        id += 1;
        let (lat, lon) = pt(x, y);
        nodes.push_str(&format!(
            "  <node id=\"{id}\" lat=\"{lat:.8}\" lon=\"{lon:.8}\"/>\n"
        ));
        id
    };
    let mut rect = |x0: f64, y0: f64, x1: f64, y1: f64| {
        let a = node(x0, y0);
        let b = node(x1, y0);
        let c = node(x1, y1);
        let d = node(x0, y1);
        [a, b, c, d, a]
    };
    let flats = rect(40.0, 40.0, 100.0, 80.0);
    let house = rect(140.0, 40.0, 152.0, 52.0);
    let school = rect(40.0, 120.0, 100.0, 160.0);
    let pond = rect(160.0, 120.0, 200.0, 160.0);
    let road = [node(0.0, 200.0), node(240.0, 200.0)];
    let coast = [node(260.0, 320.0), node(260.0, -20.0)];
    let way = |id: u32, refs: &[i64], tags: &[(&str, &str)]| {
        let mut s = format!("  <way id=\"{id}\">\n");
        for r in refs {
            s.push_str(&format!("    <nd ref=\"{r}\"/>\n"));
        }
        for (k, v) in tags {
            s.push_str(&format!("    <tag k=\"{k}\" v=\"{v}\"/>\n"));
        }
        s + "  </way>\n"
    };
    let ways = [
        way(
            1,
            &flats,
            &[
                ("building", "apartments"),
                ("building:levels", "4"),
                ("damage", "damaged"),
            ],
        ),
        way(2, &house, &[("building", "house")]),
        way(
            3,
            &school,
            &[("building", "school"), ("damage_gra", "Destroyed")],
        ),
        way(4, &pond, &[("natural", "water")]),
        way(5, &road, &[("highway", "residential")]),
        way(6, &coast, &[("natural", "coastline")]),
    ]
    .concat();
    format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<osm version=\"0.6\" generator=\"xface test\">\n{nodes}{ways}</osm>\n"
    )
}

fn cli(osm: &Path, out: &Path, bbox: Option<&str>, cell_m: f64) -> ImportCli {
    let mut args = vec![
        "xface-core map import".to_owned(),
        format!(
            "--{}",
            if osm.extension().is_some_and(|e| e == "geojson") {
                "geojson"
            } else {
                "osm"
            }
        ),
        osm.display().to_string(),
        format!("--cell-m={cell_m}"),
        "--out".into(),
        out.display().to_string(),
    ];
    if let Some(b) = bbox {
        args.push(format!("--bbox={b}"));
    }
    <ImportCli as clap::Parser>::try_parse_from(args).unwrap()
}

const SAMPLE_BBOX: &str = "140.9,38.2378,140.9034,38.2402";

#[test]
fn a_small_area_is_classified_weighted_and_loads_everywhere() {
    let dir = tempfile::tempdir().unwrap();
    let osm = dir.path().join("sample.osm");
    std::fs::write(&osm, sample_xml()).unwrap();
    let out = dir.path().join("sample.toml");
    let imported = cli(&osm, &out, Some(SAMPLE_BBOX), 10.0).run().unwrap();
    let s = &imported.summary;
    assert_eq!(s.buildings, 3);
    // The bbox is about 296 m x 267 m: 30 x 27 cells of 10 m.
    assert!(
        (29..=31).contains(&s.width) && (26..=28).contains(&s.height),
        "{s:?}"
    );
    let c = s.cells;
    // The flats (60 x 40 m) are damaged, the school (60 x 40 m) destroyed, the house intact.
    assert!((20..=30).contains(&c.damaged), "{c:?}");
    assert!((20..=30).contains(&c.rubble), "{c:?}");
    assert!((1..=4).contains(&c.building), "{c:?}");
    assert!(c.road >= 24, "{c:?}");
    // The pond (16 cells) and the sea east of x = 260 m (4 columns of 27).
    assert!(c.water >= 16 + 3 * 26, "{c:?}");
    // Collapsed school and damaged flats hold almost all of the prior.
    let p = s.prior_share;
    assert!(p.rubble + p.damaged > 0.8, "{p:?}");
    assert!(p.rubble > p.damaged && p.damaged > p.building, "{p:?}");
    assert_eq!(p.water, 0.0);

    // The file every tool reads: parses, holds the grid, and its map keeps water out.
    let file = ScenarioFile::load(&out).unwrap();
    let scenario = file.resolve_seeded(1);
    let grid = scenario.grid.as_ref().unwrap();
    let map = Map::generate(&scenario, 1).unwrap();
    assert_eq!(map.dims.cells(), grid.cells.len());
    for (i, t) in grid.cells.iter().enumerate() {
        if *t == Terrain::Water {
            assert!(map.obstacles[i]);
        }
    }
    assert!(map.is_free(map.base));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.contains("OpenStreetMap contributors"));
    assert!(text.contains("kind = \"occupancy\""));
    // The cell holding a corner of the flats: x = 40..100 m, y = 40..80 m from the
    // north-west corner.
    let flats = Cell::new(7, 6);
    assert_eq!(grid.cells[map.dims.index(flats)], Terrain::Damaged);
}

#[test]
fn the_sea_stops_at_the_coastline_and_leaves_the_land_alone() {
    let dir = tempfile::tempdir().unwrap();
    let osm = dir.path().join("sample.osm");
    std::fs::write(&osm, sample_xml()).unwrap();
    let out = dir.path().join("sample.toml");
    cli(&osm, &out, Some(SAMPLE_BBOX), 10.0).run().unwrap();
    let scenario = ScenarioFile::load(&out).unwrap().resolve_seeded(1);
    let grid = scenario.grid.unwrap();
    let w = usize::from(scenario.width);
    for (i, t) in grid.cells.iter().enumerate() {
        let x = i % w;
        // The coastline at 260 m is column 26 (centres at 5 m + 10 m k); east of it is sea.
        if x >= 27 {
            assert_eq!(*t, Terrain::Water, "cell {x},{}", i / w);
        }
        if x <= 24 && *t == Terrain::Water {
            // Only the pond is water west of the coast (x 160..200 m: columns 16..19).
            assert!((16..=19).contains(&x), "cell {x},{}", i / w);
        }
    }
}

fn niue() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/osm/niue-230109.osm.pbf")
}

/// Alofi, Niue's capital, about 3.2 x 3.3 km, from a real Geofabrik extract.
const ALOFI: &str = "-169.935,-19.07,-169.905,-19.04";

#[test]
fn a_real_extract_imports_with_its_buildings_and_the_sea() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("alofi.toml");
    let imported = cli(&niue(), &out, Some(ALOFI), 20.0).run().unwrap();
    let s = imported.summary;
    assert!(s.buildings > 100, "{s:?}");
    assert!(s.cells.building > 100, "{s:?}");
    assert!(s.cells.road > 100, "{s:?}");
    // Alofi lies on the west coast: the west of the bbox is sea.
    assert!(s.cells.water > 1000, "{s:?}");
    assert!(s.cells.open > s.cells.building, "{s:?}");
    let json = serde_json::to_value(&s).unwrap();
    for key in [
        "width",
        "height",
        "cell_m",
        "origin",
        "buildings",
        "cells",
        "prior_share",
    ] {
        assert!(json.get(key).is_some(), "{key}");
    }
    let file = ScenarioFile::load(&out).unwrap();
    let scenario = file.resolve_seeded(3);
    let map = Map::generate(&scenario, 3).unwrap();
    assert!(map.free_count() > 1000);
}

#[test]
fn bad_input_is_one_line_with_no_file_left() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never.toml");
    let truncated = dir.path().join("cut.osm.pbf");
    let bytes = std::fs::read(niue()).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let not_osm = dir.path().join("notes.txt");
    std::fs::write(&not_osm, "just some text\n").unwrap();
    let broken_xml = dir.path().join("broken.osm");
    std::fs::write(
        &broken_xml,
        "<osm><node id=\"1\" lat=\"x\" lon=\"2\"/></osm>",
    )
    .unwrap();
    let cases = [
        (
            cli(&truncated, &out, Some(ALOFI), 20.0),
            "truncated or corrupt",
        ),
        (
            cli(&not_osm, &out, Some(ALOFI), 20.0),
            "not an OpenStreetMap file",
        ),
        (cli(&broken_xml, &out, None, 20.0), "numeric `lat`"),
        (
            cli(&niue(), &out, Some("10,10,10.01,10.01"), 20.0),
            "holds none",
        ),
        (
            cli(&niue(), &out, Some("-170.2,-19.4,-169.5,-18.7"), 20.0),
            "more than 256 a side",
        ),
        (cli(&niue(), &out, Some(ALOFI), 0.0), "--cell-m"),
        (cli(&niue(), &out, Some(ALOFI), -5.0), "--cell-m"),
        (
            cli(&dir.path().join("absent.pbf"), &out, Some(ALOFI), 20.0),
            "absent.pbf",
        ),
    ];
    for (cli, want) in cases {
        let e = cli.run().unwrap_err().to_string();
        assert!(e.contains(want), "{e}");
        assert!(!e.contains('\n'), "{e}");
        assert!(!out.exists());
    }
    // Bad flags are refused by the parser.
    for bad in ["1,2,3", "5,0,4,1", "a,b,c,d"] {
        assert!(parse_bbox(bad).is_err(), "{bad}");
    }
    assert!(parse_agents("responder=0").is_err());
    assert!(parse_agents("tank=2").is_err());
    assert_eq!(
        parse_agents("responder=2,drone=1").unwrap(),
        Agents {
            responder: 2,
            drone: 1,
            robot: 0
        }
    );
}

/// A Copernicus EMS-style grading layer alone: two footprints with `damage_gra`.
#[test]
fn a_grading_layer_alone_gives_damaged_and_destroyed_buildings() {
    let (dlat, dlon) = (1.0 / 111_000.0, 1.0 / 87_300.0);
    let square = |x0: f64, y0: f64, s: f64| {
        let p = |x: f64, y: f64| format!("[{:.8}, {:.8}]", 140.9 + x * dlon, 38.24 - y * dlat);
        format!(
            "[[{}, {}, {}, {}, {}]]",
            p(x0, y0),
            p(x0 + s, y0),
            p(x0 + s, y0 + s),
            p(x0, y0 + s),
            p(x0, y0)
        )
    };
    let feature = |grade: &str, coords: String| {
        format!(
            "{{\"type\": \"Feature\", \"properties\": {{\"damage_gra\": \"{grade}\", \"obj_type\": \"11-Residential Buildings\"}}, \"geometry\": {{\"type\": \"Polygon\", \"coordinates\": {coords}}}}}"
        )
    };
    let text = format!(
        "{{\"type\": \"FeatureCollection\", \"features\": [{}, {}]}}",
        feature("Destroyed", square(20.0, 20.0, 40.0)),
        feature("Damaged", square(100.0, 20.0, 40.0))
    );
    let dir = tempfile::tempdir().unwrap();
    let layer = dir.path().join("EMSR000_AOI01_GRA_builtUpA.geojson");
    std::fs::write(&layer, text).unwrap();
    let out = dir.path().join("ems.toml");
    let s = cli(&layer, &out, Some("140.9,38.2386,140.9018,38.2400"), 10.0)
        .run()
        .unwrap()
        .summary;
    assert_eq!(s.buildings, 2);
    assert!((12..=20).contains(&s.cells.rubble), "{s:?}");
    assert!((12..=20).contains(&s.cells.damaged), "{s:?}");
    assert!(s.prior_share.rubble > s.prior_share.damaged);
    ScenarioFile::load(&out).unwrap();
    // Not GeoJSON: refused by name.
    std::fs::write(&layer, "{\"type\": \"Nonsense\"}").unwrap();
    let e = cli(&layer, &out, None, 10.0).run().unwrap_err().to_string();
    assert!(e.contains("not a GeoJSON file"), "{e}");
}
