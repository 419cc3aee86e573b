//! The command line of `xface-core map import` and the import it runs: read, lay out, write.

use std::path::PathBuf;

use xface_protocol::picture::grid::Cell;

use super::error::ImportError;
use super::osm::{Bbox, Format, Osm, read_geojson, read_pbf, read_xml, sniff};
use super::output::{Agents, Source, Summary, scenario_toml};
use super::raster::{default_base, rasterize};

/// `xface-core map import`.
#[derive(clap::Parser, Debug, Clone)]
#[command(
    name = "xface-core map import",
    about = "Write a scenario file for a real area from an OpenStreetMap extract (PBF or XML)"
)]
pub struct ImportCli {
    /// The OpenStreetMap extract: `.osm.pbf` or OSM XML (told apart by their first bytes).
    #[arg(long, required_unless_present = "geojson")]
    pub osm: Option<PathBuf>,
    /// A GeoJSON layer of building footprints (such as a Copernicus EMS grading layer with
    /// `damage_gra`), read beside the extract or alone; repeatable.
    #[arg(long)]
    pub geojson: Vec<PathBuf>,
    /// The area, `W,S,E,N` in degrees; default: every node of the file (which must then fit
    /// the grid cap at --cell-m).
    #[arg(long, value_parser = parse_bbox)]
    pub bbox: Option<Bbox>,
    /// Metres per cell side.
    #[arg(long)]
    pub cell_m: f64,
    /// The team, `KIND=N,...` (responder, drone, robot).
    #[arg(long, default_value = "responder=4", value_parser = parse_agents)]
    pub agents: Agents,
    /// The cell the team starts from, `X,Y`; default: the passable cell nearest the centre.
    #[arg(long, value_parser = parse_cell)]
    pub base: Option<Cell>,
    /// The scenario's name; default: the output file's stem.
    #[arg(long)]
    pub name: Option<String>,
    /// Where to write the scenario file (TOML). Nothing is written when the import fails.
    #[arg(long)]
    pub out: PathBuf,
    /// Print a one-line JSON summary instead of the text one.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn parse_agents(s: &str) -> Result<Agents, String> {
    let mut a = Agents::default();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (kind, n) = part
            .split_once('=')
            .ok_or_else(|| format!("`{part}`: expected KIND=N"))?;
        let n: u32 = n
            .trim()
            .parse()
            .map_err(|_| format!("`{part}`: N must be a whole number"))?;
        match kind.trim() {
            "responder" => a.responder = n,
            "drone" => a.drone = n,
            "robot" => a.robot = n,
            other => return Err(format!("`{other}`: the kinds are responder, drone, robot")),
        }
    }
    let total = a.responder + a.drone + a.robot;
    if total == 0 || total > xface_protocol::scenario::MAX_AGENTS {
        return Err(format!(
            "the team needs 1 to {} agents, got {total}",
            xface_protocol::scenario::MAX_AGENTS
        ));
    }
    Ok(a)
}

pub(super) fn parse_bbox(s: &str) -> Result<Bbox, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{s}`: expected W,S,E,N in degrees"))?;
    let [west, south, east, north] = v[..] else {
        return Err(format!("`{s}`: expected four numbers W,S,E,N"));
    };
    let ok = v.iter().all(|x| x.is_finite())
        && (-180.0..=180.0).contains(&west)
        && (-180.0..=180.0).contains(&east)
        && (-90.0..=90.0).contains(&south)
        && (-90.0..=90.0).contains(&north)
        && west < east
        && south < north;
    if !ok {
        return Err(format!(
            "`{s}`: need -180 <= W < E <= 180 and -90 <= S < N <= 90"
        ));
    }
    Ok(Bbox {
        west,
        south,
        east,
        north,
    })
}

fn parse_cell(s: &str) -> Result<Cell, String> {
    let (x, y) = s
        .split_once(',')
        .ok_or_else(|| format!("`{s}`: expected X,Y"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<u16>()
            .map_err(|_| format!("`{s}`: X and Y are cell numbers"))
    };
    Ok(Cell::new(parse(x)?, parse(y)?))
}

/// What an import produced: the scenario file's text and its summary.
#[derive(Debug)]
pub struct Imported {
    pub toml: String,
    pub summary: Summary,
}

/// Nodes within this many degrees outside the bbox are kept, so that a building or road on
/// its edge keeps its shape (about 1 km).
const MARGIN_DEG: f64 = 0.01;

impl ImportCli {
    /// Reads, lays out and writes; the file appears only once everything succeeded (written to
    /// a temporary name beside it, then renamed).
    pub fn run(&self) -> Result<Imported, ImportError> {
        let imported = self.import()?;
        let tmp = self.out.with_extension("toml.partial");
        let io = |source| ImportError::Io {
            path: self.out.display().to_string(),
            source,
        };
        std::fs::write(&tmp, &imported.toml).map_err(io)?;
        std::fs::rename(&tmp, &self.out).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e)
        })?;
        Ok(imported)
    }

    /// Everything but the writing.
    pub fn import(&self) -> Result<Imported, ImportError> {
        let mut osm = match &self.osm {
            Some(path) => read(path, self.bbox.map(|b| b.grown(MARGIN_DEG)))?,
            None => Osm::default(),
        };
        for path in &self.geojson {
            let text = std::fs::read_to_string(path).map_err(|source| ImportError::Io {
                path: path.display().to_string(),
                source,
            })?;
            osm.areas.extend(read_geojson(path, &text)?);
        }
        let named = || {
            self.osm
                .iter()
                .chain(&self.geojson)
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let bbox = match self.bbox {
            Some(b) => b,
            None => extent(&osm).ok_or_else(|| ImportError::Osm {
                path: named(),
                reason: "holds no nodes or footprints".into(),
            })?,
        };
        let points = osm
            .nodes
            .values()
            .chain(osm.areas.iter().flat_map(|a| a.rings.iter().flatten()));
        if !points.clone().any(|p| bbox.contains(*p)) {
            return Err(ImportError::Input(format!(
                "the bbox {},{},{},{} holds none of the data's {} nodes and {} footprints: no map data there",
                bbox.west,
                bbox.south,
                bbox.east,
                bbox.north,
                osm.nodes_seen,
                osm.areas.len()
            )));
        }
        let raster = rasterize(&osm, bbox, self.cell_m)?;
        let base = match self.base {
            Some(b) => {
                if !raster.dims.contains(b) {
                    return Err(ImportError::Input(format!(
                        "--base {},{} lies outside the {}x{} grid",
                        b.x, b.y, raster.dims.width, raster.dims.height
                    )));
                }
                if raster.cells[raster.dims.index(b)].blocks_ground() {
                    return Err(ImportError::Input(format!(
                        "--base {},{} is water: the team cannot stand there",
                        b.x, b.y
                    )));
                }
                b
            }
            None => default_base(&raster).ok_or_else(|| {
                ImportError::Input("the whole area is water: nowhere to stand".into())
            })?,
        };
        let name = self.name.clone().unwrap_or_else(|| {
            self.out
                .file_stem()
                .map(|s| s.to_string_lossy().trim_end_matches(".toml").to_owned())
                .unwrap_or_else(|| "imported".into())
        });
        let source = Source {
            file: self
                .osm
                .iter()
                .chain(&self.geojson)
                .map(|p| {
                    p.file_name().map_or_else(
                        || p.display().to_string(),
                        |f| f.to_string_lossy().into_owned(),
                    )
                })
                .collect::<Vec<_>>()
                .join(", "),
            bbox,
        };
        let summary = Summary::of(&raster);
        let toml = scenario_toml(&raster, &name, base, self.agents, &source);
        Ok(Imported { toml, summary })
    }
}

/// Reads an extract in either format.
fn read(path: &std::path::Path, keep: Option<Bbox>) -> Result<Osm, ImportError> {
    use std::io::Read;
    let io = |source| ImportError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut head = [0u8; 64];
    let n = {
        let mut f = std::fs::File::open(path).map_err(io)?;
        let mut n = 0;
        while n < head.len() {
            match f.read(&mut head[n..]).map_err(io)? {
                0 => break,
                k => n += k,
            }
        }
        n
    };
    match sniff(&head[..n]) {
        Some(Format::Pbf) => read_pbf(path, keep),
        Some(Format::Xml) => {
            let f = std::fs::File::open(path).map_err(io)?;
            read_xml(path, std::io::BufReader::new(f), keep)
        }
        None => Err(ImportError::Osm {
            path: path.display().to_string(),
            reason: "not an OpenStreetMap file (neither PBF nor OSM XML)".into(),
        }),
    }
}

/// The extent of the nodes and footprints.
fn extent(osm: &Osm) -> Option<Bbox> {
    let mut it = osm
        .nodes
        .values()
        .chain(osm.areas.iter().flat_map(|a| a.rings.iter().flatten()));
    let first = it.next()?;
    let mut b = Bbox {
        west: first.lon,
        south: first.lat,
        east: first.lon,
        north: first.lat,
    };
    for p in it {
        b.west = b.west.min(p.lon);
        b.east = b.east.max(p.lon);
        b.south = b.south.min(p.lat);
        b.north = b.north.max(p.lat);
    }
    Some(b)
}
