//! The imported area as a scenario file and as the one-line JSON summary of `--json`.

use std::fmt::Write as _;

use serde::Serialize;
use xface_protocol::picture::grid::Cell;
use xface_protocol::picture::terrain::Terrain;

use super::osm::Bbox;
use super::raster::Raster;

/// Agents per kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Agents {
    pub responder: u32,
    pub drone: u32,
    pub robot: u32,
}

/// Where the data came from, for the file's header.
#[derive(Clone, Debug)]
pub struct Source {
    pub file: String,
    pub bbox: Bbox,
}

/// Per class: a count of cells, or a share of the prior's mass.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PerClass<T> {
    pub building: T,
    pub damaged: T,
    pub rubble: T,
    pub road: T,
    pub water: T,
    pub open: T,
}

impl<T: Copy> PerClass<T> {
    fn get_mut(&mut self, t: Terrain) -> &mut T {
        match t {
            Terrain::Building => &mut self.building,
            Terrain::Damaged => &mut self.damaged,
            Terrain::Rubble => &mut self.rubble,
            Terrain::Road => &mut self.road,
            Terrain::Water => &mut self.water,
            Terrain::Open => &mut self.open,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Origin {
    pub lat: f64,
    pub lon: f64,
}

/// `map import --json`: `{"width", "height", "cell_m", "origin": {"lat", "lon"}, "buildings",
/// "cells": {per class}, "prior_share": {per class}}`; `origin` is the centre of cell (0, 0).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub width: u16,
    pub height: u16,
    pub cell_m: f64,
    pub origin: Origin,
    pub buildings: usize,
    pub cells: PerClass<u32>,
    pub prior_share: PerClass<f64>,
}

impl Summary {
    pub fn of(r: &Raster) -> Self {
        let mut cells = PerClass::<u32>::default();
        let mut mass = PerClass::<f64>::default();
        for (&t, &o) in r.cells.iter().zip(&r.occupancy) {
            *cells.get_mut(t) += 1;
            *mass.get_mut(t) += o;
        }
        let total: f64 = r.occupancy.iter().sum();
        let share = |m: f64| if total > 0.0 { m / total } else { 0.0 };
        Self {
            width: r.dims.width,
            height: r.dims.height,
            cell_m: r.cell_m,
            origin: Origin {
                lat: r.geo.origin[0],
                lon: r.geo.origin[1],
            },
            buildings: r.buildings,
            cells,
            prior_share: PerClass {
                building: share(mass.building),
                damaged: share(mass.damaged),
                rubble: share(mass.rubble),
                road: share(mass.road),
                water: share(mass.water),
                open: share(mass.open),
            },
        }
    }

    /// The human summary (without `--json`).
    pub fn text(&self, out: &str) -> String {
        let c = &self.cells;
        let p = &self.prior_share;
        format!(
            "wrote {out}: {}x{} cells of {} m, origin (centre of cell 0,0) {:.6},{:.6}, {} buildings\n\
             cells: building {}, damaged {}, rubble {}, road {}, water {}, open {}\n\
             prior: building {:.1} %, damaged {:.1} %, rubble {:.1} %, road {:.1} %, open {:.1} %\n",
            self.width,
            self.height,
            self.cell_m,
            self.origin.lat,
            self.origin.lon,
            self.buildings,
            c.building,
            c.damaged,
            c.rubble,
            c.road,
            c.water,
            c.open,
            100.0 * p.building,
            100.0 * p.damaged,
            100.0 * p.rubble,
            100.0 * p.road,
            100.0 * p.open,
        )
    }
}

/// The expected people trapped in the area, and the survivors a simulated world places (that
/// many rounded, at least one, at most a quarter of the passable cells).
fn survivors(r: &Raster) -> (f64, u32) {
    let expected: f64 = r.occupancy.iter().sum();
    let passable = r.cells.iter().filter(|c| !c.blocks_ground()).count() as f64;
    let n = expected.round().clamp(1.0, (passable / 4.0).max(1.0));
    (expected.max(1e-3), n as u32)
}

/// Three significant digits, enough for a prior and short in the file.
fn sig3(v: f64) -> String {
    if v == 0.0 {
        return "0.0".into();
    }
    // `1.23e-4`, `4.50e0`: TOML floats.
    format!("{v:.2e}")
}

/// The scenario file. Keys as docs/file-formats.md describes them; the sensor values are the
/// project's field defaults (a team edits them for its own sensors).
pub fn scenario_toml(r: &Raster, name: &str, base: Cell, agents: Agents, src: &Source) -> String {
    let (expected, n) = survivors(r);
    let b = src.bbox;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# A real area, imported by `xface-core map import` from {} (bbox {},{},{},{}).\n\
         # Map data (c) OpenStreetMap contributors, available under the Open Database License\n\
         # (ODbL 1.0, https://www.openstreetmap.org/copyright).\n\
         # Cell (0, 0)'s north-west corner is the bbox's north-west corner; x runs east, y south.\n\
         # buildings: {}",
        src.file, b.west, b.south, b.east, b.north, r.buildings
    );
    let _ = writeln!(s, "name = {}", toml_string(name));
    let _ = writeln!(s, "map = \"grid\"");
    let _ = writeln!(s, "width = {}", r.dims.width);
    let _ = writeln!(s, "height = {}", r.dims.height);
    let _ = writeln!(s, "cell_m = {:?}", r.cell_m);
    let _ = writeln!(s, "speed_mps = 1.0");
    let _ = writeln!(s, "hours = 8.0");
    let _ = writeln!(
        s,
        "# The simulated world's survivors: the expected people trapped, rounded (at least 1)."
    );
    let _ = writeln!(s, "survivors = {n}");
    let _ = writeln!(s, "expected_survivors = {}", sig3(expected));
    let _ = writeln!(s, "detection_prob = 0.7");
    let _ = writeln!(s, "false_alarm_prob = 0.01");
    let _ = writeln!(s, "scan_requirement = 2");
    let _ = writeln!(s, "scan_range = 1");
    let _ = writeln!(s, "scan_s = 60.0");
    let _ = writeln!(s, "base = [{}, {}]", base.x, base.y);
    let _ = writeln!(s, "\n[agents]");
    let _ = writeln!(s, "responder = {}", agents.responder);
    let _ = writeln!(s, "drone = {}", agents.drone);
    let _ = writeln!(s, "robot = {}", agents.robot);
    let _ = writeln!(s, "\n[geo]");
    let _ = writeln!(s, "origin = [{:?}, {:?}]", r.geo.origin[0], r.geo.origin[1]);
    let _ = writeln!(s, "rotation_deg = 0.0");
    let _ = writeln!(
        s,
        "\n[grid]\n# One letter per cell, row y = 0 (north) first: . open, r road, b building,\n\
         # d damaged building, x rubble, w water.\nrows = ["
    );
    let w = usize::from(r.dims.width);
    for row in r.cells.chunks(w) {
        let line: String = row.iter().map(|t| t.letter()).collect();
        let _ = writeln!(s, "  \"{line}\",");
    }
    let _ = writeln!(
        s,
        "]\n# Expected people trapped per cell, row by row (only the shares matter).\noccupancy = ["
    );
    for row in r.occupancy.chunks(w) {
        let line: Vec<String> = row.iter().map(|&v| sig3(v)).collect();
        let _ = writeln!(s, "  [{}],", line.join(", "));
    }
    let _ = writeln!(s, "]");
    let _ = writeln!(
        s,
        "\n# The simulated truth: survivors drawn by the occupancy above.\n[truth.placement]\nkind = \"occupancy\""
    );
    s
}

fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}
