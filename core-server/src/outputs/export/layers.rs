//! What every export draws, computed once per call: sectors, scanned ground, tracks, finds and
//! agents on the globe, with the names, colours and texts the three formats share.

use std::collections::BTreeSet;

use time::OffsetDateTime;
use time::format_description::well_known::Rfc3339;
use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{AgentStatus, FindState};

use crate::outputs::geo::{CellMgrs, GeoFrame, LatLonDeg};
use crate::outputs::outline::{GridPolygon, outline};
use crate::outputs::view::{MissionView, SectorSummary};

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
pub(super) type Ring = Vec<LatLonDeg>;

/// A polygon on the globe: outer ring counter-clockwise on the map, holes clockwise.
#[derive(Clone, Debug)]
pub(super) struct GeoPolygon {
    pub(super) outer: Ring,
    pub(super) holes: Vec<Ring>,
}

#[derive(Clone, Debug)]
pub(super) struct SectorLayer {
    pub(super) summary: SectorSummary,
    pub(super) name: String,
    pub(super) polygons: Vec<GeoPolygon>,
}

#[derive(Clone, Debug)]
pub(super) struct Survivor {
    /// 1-based, in order of confirmation.
    pub(super) number: usize,
    pub(super) cell: Cell,
    /// `None` for a cell flagged confirmed without a confirmation record.
    pub(super) time_s: Option<f64>,
    pub(super) agents: Vec<u32>,
    pub(super) at: LatLonDeg,
    pub(super) mgrs: Option<String>,
}

#[derive(Clone, Debug)]
pub(super) struct Pending {
    pub(super) cell: Cell,
    pub(super) positives: u32,
    /// The find's posterior now (above 0.5: below it a cell is no find).
    pub(super) posterior: f64,
    pub(super) at: LatLonDeg,
    pub(super) mgrs: Option<String>,
}

#[derive(Clone, Debug)]
pub(super) struct TrackLayer {
    pub(super) agent: u32,
    pub(super) kind: Option<AgentKind>,
    /// Mission time (s), cell and its centre, oldest first.
    pub(super) points: Vec<(f64, Cell, LatLonDeg)>,
}

#[derive(Clone, Debug)]
pub(super) struct AgentPoint {
    pub(super) status: AgentStatus,
    pub(super) at: LatLonDeg,
    pub(super) mgrs: Option<String>,
}

/// Everything the three formats draw, in one place.
#[derive(Clone, Debug)]
pub(super) struct Layers {
    pub(super) area: GeoPolygon,
    pub(super) sectors: Vec<SectorLayer>,
    pub(super) scanned: Vec<GeoPolygon>,
    pub(super) scanned_cells: usize,
    pub(super) tracks: Vec<TrackLayer>,
    pub(super) pending: Vec<Pending>,
    pub(super) survivors: Vec<Survivor>,
    pub(super) agents: Vec<AgentPoint>,
}

impl Layers {
    pub(super) fn of(view: &MissionView, frame: &GeoFrame) -> Self {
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

pub(super) fn on_globe(frame: &GeoFrame, p: &GridPolygon) -> GeoPolygon {
    let ring = |r: &[(f64, f64)]| r.iter().map(|&(x, y)| frame.point(x, y)).collect();
    GeoPolygon {
        outer: ring(&p.outer),
        holes: p.holes.iter().map(|h| ring(h)).collect(),
    }
}

/// "Sector A" for agent 1, ..., "Sector Z", "Sector AA" for agent 27 (bijective base 26, as
/// spreadsheet columns); agent 0, if any, is "Sector 0".
pub(super) fn sector_name(agent: u32) -> String {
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
pub(super) fn colour(agent: u32) -> [u8; 3] {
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

pub(super) fn css(rgb: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", rgb[0], rgb[1], rgb[2])
}

/// KML's `aabbggrr`.
pub(super) fn kml_colour(rgb: [u8; 3], alpha: u8) -> String {
    format!("{alpha:02x}{:02x}{:02x}{:02x}", rgb[2], rgb[1], rgb[0])
}

/// 7 decimals: about 1 cm on the ground.
pub(super) fn r7(v: f64) -> f64 {
    (v * 1e7).round() / 1e7
}

pub(super) fn rfc3339(ms: u64) -> Option<String> {
    date_time(ms).and_then(|t| t.format(&Rfc3339).ok())
}

pub(super) fn date_time(ms: u64) -> Option<OffsetDateTime> {
    OffsetDateTime::from_unix_timestamp_nanos(i128::from(ms) * 1_000_000).ok()
}

pub(super) fn kind_str(kind: Option<AgentKind>) -> Option<&'static str> {
    kind.map(AgentKind::as_str)
}

pub(super) fn agent_label(agent: u32, kind: Option<AgentKind>) -> String {
    match kind {
        Some(k) => format!("agent {agent} ({k})"),
        None => format!("agent {agent}"),
    }
}

pub(super) fn join_ids(agents: &[u32]) -> String {
    agents
        .iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

pub(super) fn percent(v: f64) -> String {
    format!("{:.1} %", v * 100.0)
}

pub(super) fn survivor_text(s: &Survivor) -> String {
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

pub(super) fn sector_text(s: &SectorLayer) -> String {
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
