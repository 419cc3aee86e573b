//! OSM features laid on the grid: each cell's class and survivor weight.
//!
//! The grid is laid in the core's own frame ([`GeoFrame`]: azimuthal equidistant about the
//! centre of cell (0, 0), so distances and bearings from the origin are exact, and every
//! export, the CoT stream and the agents map positions through the same frame). Cell (0, 0)'s
//! north-west corner is the bbox's north-west corner; x runs east, y south.
//!
//! A cell takes the class of what covers its centre, by precedence: a building (its class
//! from its damage: intact or minor -> building, major -> damaged, destroyed -> rubble), then a
//! road, then water (tagged water areas, and the sea: the side of `natural=coastline` that OSM
//! puts on the right of the way, flooded out to the grid's edge), else open. A building too
//! small to cover any cell centre takes the cell of its centroid. A road takes every cell its
//! centre line passes through (so it is connected) and the cells within half its width.

use std::collections::{HashMap, VecDeque};

use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::picture::terrain::Terrain;
use xface_protocol::scenario::{Geo, MAX_SIDE};

use super::error::ImportError;
use super::osm::{Bbox, Deg, Osm, Way, tag};
use super::tags::{Damage, damage_of, is_building, trapped};
use crate::outputs::geo::{GeoFrame, LatLonDeg};

/// A polygon's rings in grid coordinates (cells; centres at integers), outer and inner alike
/// (the even-odd rule makes holes of inner rings).
type Rings = Vec<Vec<(f64, f64)>>;

/// The grid of an area.
#[derive(Clone, Debug)]
pub struct Raster {
    pub dims: Dims,
    pub cell_m: f64,
    /// The frame's `[geo]`: the centre of cell (0, 0) and no rotation.
    pub geo: Geo,
    pub cells: Vec<Terrain>,
    /// Expected people trapped, per cell.
    pub occupancy: Vec<f64>,
    /// Buildings (ways and multipolygons) that reached the grid.
    pub buildings: usize,
}

/// People outdoors: every passable cell's weight is at least this share of the mean weight of
/// the building cells, so no open cell is ruled out.
pub const OUTDOOR_SHARE: f64 = 0.01;

/// Lays `osm` on a grid of `cell_m` metre cells over `bbox`.
pub fn rasterize(osm: &Osm, bbox: Bbox, cell_m: f64) -> Result<Raster, ImportError> {
    if !(cell_m.is_finite() && cell_m > 0.0) {
        return Err(ImportError::Input(format!(
            "--cell-m must be a positive number of metres, got {cell_m}"
        )));
    }
    // A first frame at the bbox's north-west corner gives the grid's extent and the centre of
    // cell (0, 0); the grid's frame is then centred there.
    let corner = Geo {
        origin: [bbox.north, bbox.west],
        rotation_deg: 0.0,
    };
    let probe = GeoFrame::new(&corner, cell_m, Dims::new(1, 1));
    let mut far_x: f64 = 0.0;
    let mut far_y: f64 = 0.0;
    for (lat, lon) in [
        (bbox.north, bbox.east),
        (bbox.south, bbox.west),
        (bbox.south, bbox.east),
    ] {
        let (x, y) = probe.to_grid(LatLonDeg { lat, lon });
        far_x = far_x.max(x);
        far_y = far_y.max(y);
    }
    let (w, h) = (far_x.ceil().max(2.0), far_y.ceil().max(2.0));
    if w > f64::from(MAX_SIDE) || h > f64::from(MAX_SIDE) {
        return Err(ImportError::Input(format!(
            "the bbox is {w:.0} x {h:.0} cells of {cell_m} m, more than {MAX_SIDE} a side: give a larger --cell-m (at least {:.0}) or a smaller --bbox",
            (far_x.max(far_y) * cell_m / f64::from(MAX_SIDE)).ceil()
        )));
    }
    let centre = probe.point(0.5, 0.5);
    let geo = Geo {
        origin: [centre.lat, centre.lon],
        rotation_deg: 0.0,
    };
    let dims = Dims::new(w as u16, h as u16);
    let frame = GeoFrame::new(&geo, cell_m, dims);
    let mut grid = Builder::new(osm, frame);
    grid.lay();
    Ok(Raster {
        dims,
        cell_m,
        geo,
        cells: grid.cells,
        occupancy: grid.occupancy,
        buildings: grid.buildings,
    })
}

struct Builder<'a> {
    osm: &'a Osm,
    frame: GeoFrame,
    dims: Dims,
    projected: HashMap<i64, (f64, f64)>,
    cells: Vec<Terrain>,
    occupancy: Vec<f64>,
    buildings: usize,
}

impl<'a> Builder<'a> {
    fn new(osm: &'a Osm, frame: GeoFrame) -> Self {
        let dims = frame.dims();
        Self {
            osm,
            frame,
            dims,
            projected: HashMap::new(),
            cells: vec![Terrain::Open; dims.cells()],
            occupancy: vec![0.0; dims.cells()],
            buildings: 0,
        }
    }

    fn xy(&mut self, id: i64) -> Option<(f64, f64)> {
        if let Some(&p) = self.projected.get(&id) {
            return Some(p);
        }
        let Deg { lat, lon } = *self.osm.nodes.get(&id)?;
        let p = self.frame.to_grid(LatLonDeg { lat, lon });
        self.projected.insert(id, p);
        Some(p)
    }

    /// A way's points in grid coordinates; `None` when a node is missing.
    fn line(&mut self, way: &Way) -> Option<Vec<(f64, f64)>> {
        way.refs.iter().map(|&r| self.xy(r)).collect()
    }

    /// A way's runs of known points: a line that leaves the kept area (its nodes beyond the
    /// bbox's margin were not kept) is cut there, and what lies in the area stays.
    fn runs(&mut self, way: &Way) -> Vec<Vec<(f64, f64)>> {
        let mut runs = vec![Vec::new()];
        for &r in &way.refs {
            match self.xy(r) {
                Some(p) => runs.last_mut().map_or((), |run| run.push(p)),
                None => {
                    if runs.last().is_some_and(|run| !run.is_empty()) {
                        runs.push(Vec::new());
                    }
                }
            }
        }
        runs.retain(|run| run.len() >= 2);
        runs
    }

    fn lay(&mut self) {
        let osm = self.osm;
        // Areas: closed ways, and multipolygon relations assembled from their ways.
        let mut areas: Vec<(Rings, &'a [(String, String)])> = Vec::new();
        for way in osm.ways.values() {
            if way.refs.len() >= 4 && way.refs.first() == way.refs.last() {
                if let Some(ring) = self.line(way) {
                    areas.push((vec![ring], &way.tags));
                }
            }
        }
        for area in &osm.areas {
            let rings: Rings = area
                .rings
                .iter()
                .map(|r| {
                    r.iter()
                        .map(|p| {
                            self.frame.to_grid(LatLonDeg {
                                lat: p.lat,
                                lon: p.lon,
                            })
                        })
                        .collect()
                })
                .collect();
            areas.push((rings, &area.tags));
        }
        for rel in &osm.relations {
            if !matches!(
                tag(&rel.tags, "type"),
                Some("multipolygon") | Some("boundary") | None
            ) {
                continue;
            }
            let members: Vec<&Way> = rel
                .ways
                .iter()
                .filter(|(role, _)| matches!(role.as_str(), "outer" | "inner" | ""))
                .filter_map(|(_, id)| osm.ways.get(id))
                .collect();
            let rings = self.assemble(&members);
            if !rings.is_empty() {
                areas.push((rings, &rel.tags));
            }
        }
        // Water, then the sea, then roads, then buildings, each over what came before.
        for (rings, tags) in &areas {
            if is_water(tags) && !is_building(tags) {
                for i in self.covered(rings) {
                    self.cells[i] = Terrain::Water;
                }
            }
        }
        self.flood_sea();
        let roads: Vec<&Way> = osm
            .ways
            .values()
            .filter(|w| road_width_m(&w.tags).is_some())
            .collect();
        for way in roads {
            let width = road_width_m(&way.tags).unwrap_or(0.0);
            for line in self.runs(way) {
                for i in self.along(&line, width / 2.0 / self.frame.cell_m()) {
                    self.cells[i] = Terrain::Road;
                }
            }
        }
        let mut per_building: Vec<(Vec<usize>, f64)> = Vec::new();
        for (rings, tags) in &areas {
            if !is_building(tags) {
                continue;
            }
            let mut cells = self.covered(rings);
            if cells.is_empty() {
                let Some(c) = centroid(rings).and_then(|(x, y)| self.cell_at(x, y)) else {
                    continue;
                };
                cells.push(c);
            }
            let class = match damage_of(tags).unwrap_or(Damage::None) {
                Damage::None | Damage::Minor => Terrain::Building,
                Damage::Major => Terrain::Damaged,
                Damage::Destroyed => Terrain::Rubble,
            };
            for &i in &cells {
                // The worst class wins where buildings overlap.
                if rank(class) > rank(self.cells[i]) {
                    self.cells[i] = class;
                }
            }
            let cell_area = self.frame.cell_m() * self.frame.cell_m();
            let area_m2 = area(rings) * cell_area;
            per_building.push((cells, trapped(tags, area_m2)));
            self.buildings += 1;
        }
        for (cells, people) in per_building {
            let share = people / cells.len() as f64;
            for i in cells {
                self.occupancy[i] += share;
            }
        }
        let built: Vec<f64> = self
            .cells
            .iter()
            .zip(&self.occupancy)
            .filter(|(c, _)| is_built(**c))
            .map(|(_, &o)| o)
            .collect();
        let mean = if built.is_empty() {
            1.0
        } else {
            built.iter().sum::<f64>() / built.len() as f64
        };
        let floor = if mean > 0.0 {
            mean * OUTDOOR_SHARE
        } else {
            1.0
        };
        for (o, c) in self.occupancy.iter_mut().zip(&self.cells) {
            if !c.blocks_ground() {
                *o = o.max(floor);
            } else {
                *o = 0.0;
            }
        }
    }

    fn cell_at(&self, x: f64, y: f64) -> Option<usize> {
        self.dims
            .checked(x.round() as i32, y.round() as i32)
            .map(|c| self.dims.index(c))
    }

    /// Cells whose centre lies inside the rings (even-odd).
    fn covered(&self, rings: &Rings) -> Vec<usize> {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for &(x, y) in rings.iter().flatten() {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        let (w, h) = (i64::from(self.dims.width), i64::from(self.dims.height));
        let (cx0, cx1) = ((x0.ceil() as i64).max(0), (x1.floor() as i64).min(w - 1));
        let (cy0, cy1) = ((y0.ceil() as i64).max(0), (y1.floor() as i64).min(h - 1));
        let mut out = Vec::new();
        for cy in cy0..=cy1 {
            for cx in cx0..=cx1 {
                if inside(rings, cx as f64, cy as f64) {
                    out.push((cy * w + cx) as usize);
                }
            }
        }
        out
    }

    /// Cells a line passes through, and those whose centre is within `half` cells of it.
    fn along(&self, line: &[(f64, f64)], half: f64) -> Vec<usize> {
        let mut out = Vec::new();
        for seg in line.windows(2) {
            let (a, b) = (seg[0], seg[1]);
            for c in supercover(a, b) {
                if let Some(i) = self.cell_index(c) {
                    out.push(i);
                }
            }
            if half > 0.5 {
                let r = half.ceil() as i64;
                let (lo_x, hi_x) = (
                    a.0.min(b.0).floor() as i64 - r,
                    a.0.max(b.0).ceil() as i64 + r,
                );
                let (lo_y, hi_y) = (
                    a.1.min(b.1).floor() as i64 - r,
                    a.1.max(b.1).ceil() as i64 + r,
                );
                for cy in lo_y..=hi_y {
                    for cx in lo_x..=hi_x {
                        if distance_to_segment((cx as f64, cy as f64), a, b) <= half
                            && let Some(i) = self.cell_index((cx, cy))
                        {
                            out.push(i);
                        }
                    }
                }
            }
        }
        out
    }

    fn cell_index(&self, (x, y): (i64, i64)) -> Option<usize> {
        let (x, y) = (i32::try_from(x).ok()?, i32::try_from(y).ok()?);
        self.dims.checked(x, y).map(|c| self.dims.index(c))
    }

    /// The sea: OSM draws `natural=coastline` with the land on its left. The coastline cells
    /// split the grid into regions; each coastline segment votes its right-hand neighbour
    /// region sea and its left-hand one land, and a region is sea when its sea votes win. A
    /// vote by region rather than a flood from each segment's right keeps one odd segment (a
    /// pier drawn as coast, a bend tighter than a cell) from drowning the land.
    fn flood_sea(&mut self) {
        let coast: Vec<Vec<(f64, f64)>> = self
            .osm
            .ways
            .values()
            .filter(|w| tag(&w.tags, "natural") == Some("coastline"))
            .collect::<Vec<_>>()
            .into_iter()
            .flat_map(|w| self.runs(w))
            .collect();
        if coast.is_empty() {
            return;
        }
        let n = self.dims.cells();
        let mut wall = vec![false; n];
        for line in &coast {
            for seg in line.windows(2) {
                for c in supercover(seg[0], seg[1]) {
                    if let Some(i) = self.cell_index(c) {
                        wall[i] = true;
                    }
                }
            }
        }
        // Regions of the cells off the coastline, 4-connected.
        let mut region = vec![usize::MAX; n];
        let mut regions = 0;
        let mut queue = VecDeque::new();
        for start in 0..n {
            if wall[start] || region[start] != usize::MAX {
                continue;
            }
            region[start] = regions;
            queue.push_back(start);
            while let Some(i) = queue.pop_front() {
                for nb in self.dims.neighbours(self.dims.cell(i)) {
                    let j = self.dims.index(nb);
                    if !wall[j] && region[j] == usize::MAX {
                        region[j] = regions;
                        queue.push_back(j);
                    }
                }
            }
            regions += 1;
        }
        // Votes: a point a little right of each segment's middle says sea, left says land.
        let mut votes = vec![0i64; regions];
        for line in &coast {
            for seg in line.windows(2) {
                let (a, b) = (seg[0], seg[1]);
                let (dx, dy) = (b.0 - a.0, b.1 - a.1);
                let len = dx.hypot(dy);
                if len == 0.0 {
                    continue;
                }
                // With y pointing south, the right-hand normal of (dx, dy) seen north-up is
                // (-dy, dx): heading east, it points to +y, south.
                let (nx, ny) = (-dy / len, dx / len);
                let (mx, my) = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
                for (side, vote) in [(1.0, 1), (-1.0, -1)] {
                    if let Some(i) = self.cell_at(mx + side * nx, my + side * ny)
                        && region[i] != usize::MAX
                    {
                        votes[region[i]] += vote;
                    }
                }
            }
        }
        for (i, cell) in self.cells.iter_mut().enumerate() {
            if region[i] != usize::MAX && votes[region[i]] > 0 {
                *cell = Terrain::Water;
            }
        }
    }
}

/// Whether the tags describe a water area.
fn is_water(tags: &[(String, String)]) -> bool {
    tag(tags, "natural") == Some("water")
        || tag(tags, "waterway") == Some("riverbank")
        || matches!(tag(tags, "landuse"), Some("reservoir" | "basin"))
        || tag(tags, "water").is_some()
}

/// A road's width in metres by `highway=*` (`None`: not a road agents use).
pub fn road_width_m(tags: &[(String, String)]) -> Option<f64> {
    Some(match tag(tags, "highway")? {
        "motorway" | "trunk" | "motorway_link" | "trunk_link" => 14.0,
        "primary" | "primary_link" => 10.0,
        "secondary" | "secondary_link" => 8.0,
        "tertiary" | "tertiary_link" => 7.0,
        "residential" | "unclassified" | "living_street" | "road" => 6.0,
        "service" | "track" => 4.0,
        "pedestrian" | "footway" | "path" | "steps" | "cycleway" | "bridleway" | "corridor" => 2.0,
        _ => return None,
    })
}

fn is_built(t: Terrain) -> bool {
    matches!(t, Terrain::Building | Terrain::Damaged | Terrain::Rubble)
}

fn rank(t: Terrain) -> u8 {
    match t {
        Terrain::Building => 1,
        Terrain::Damaged => 2,
        Terrain::Rubble => 3,
        _ => 0,
    }
}

/// Even-odd point-in-polygon over all rings.
fn inside(rings: &Rings, x: f64, y: f64) -> bool {
    rings.iter().filter(|ring| crosses(ring, x, y)).count() % 2 == 1
}

/// Whether a ray east from `(x, y)` crosses `ring` an odd number of times.
fn crosses(ring: &[(f64, f64)], x: f64, y: f64) -> bool {
    let n = ring.len();
    if n < 3 {
        return false;
    }
    let mut odd = false;
    let mut j = n - 1;
    for i in 0..n {
        let (xi, yi) = ring[i];
        let (xj, yj) = ring[j];
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            odd = !odd;
        }
        j = i;
    }
    odd
}

/// The area (in cells) of the rings: each ring counts as a hole where it lies inside a larger
/// one, as an outer ring (another part of the building) otherwise.
fn area(rings: &Rings) -> f64 {
    let size = |ring: &[(f64, f64)]| -> f64 {
        let n = ring.len();
        let twice: f64 = (0..n)
            .map(|i| {
                let (a, b) = (ring[i], ring[(i + 1) % n]);
                a.0 * b.1 - b.0 * a.1
            })
            .sum();
        twice.abs() / 2.0
    };
    let sizes: Vec<f64> = rings.iter().map(|r| size(r)).collect();
    let mut total = 0.0;
    for (k, ring) in rings.iter().enumerate() {
        let Some(&(x, y)) = ring.first() else {
            continue;
        };
        let hole = rings
            .iter()
            .enumerate()
            .any(|(j, other)| j != k && sizes[j] > sizes[k] && crosses(other, x, y));
        total += if hole { -sizes[k] } else { sizes[k] };
    }
    total.max(0.0)
}

fn centroid(rings: &Rings) -> Option<(f64, f64)> {
    let ring = rings.first()?;
    let n = ring.len() as f64;
    if n == 0.0 {
        return None;
    }
    let (sx, sy) = ring
        .iter()
        .fold((0.0, 0.0), |(a, b), &(x, y)| (a + x, b + y));
    Some((sx / n, sy / n))
}

/// Every cell (centres at integers) a segment passes through, 4-connected, so that nothing can
/// slip across it between two cells that touch only at a corner.
fn supercover(a: (f64, f64), b: (f64, f64)) -> Vec<(i64, i64)> {
    let (mut x, mut y) = (a.0.round() as i64, a.1.round() as i64);
    let (x_end, y_end) = (b.0.round() as i64, b.1.round() as i64);
    let mut out = vec![(x, y)];
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (step_x, step_y) = (dx.signum() as i64, dy.signum() as i64);
    // Parameter along the segment at which the next vertical / horizontal cell edge is met.
    let next = |p: f64, d: f64, c: i64| -> f64 {
        if d > 0.0 {
            ((c as f64 + 0.5) - p) / d
        } else if d < 0.0 {
            ((c as f64 - 0.5) - p) / d
        } else {
            f64::INFINITY
        }
    };
    let (mut tx, mut ty) = (next(a.0, dx, x), next(a.1, dy, y));
    let (dtx, dty) = (
        if dx == 0.0 {
            f64::INFINITY
        } else {
            1.0 / dx.abs()
        },
        if dy == 0.0 {
            f64::INFINITY
        } else {
            1.0 / dy.abs()
        },
    );
    let limit = (x_end - x).abs() + (y_end - y).abs();
    for _ in 0..limit {
        if tx <= ty {
            x += step_x;
            tx += dtx;
        } else {
            y += step_y;
            ty += dty;
        }
        out.push((x, y));
    }
    out
}

fn distance_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 == 0.0 {
        0.0
    } else {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    };
    (p.0 - (a.0 + t * dx)).hypot(p.1 - (a.1 + t * dy))
}

impl Builder<'_> {
    /// Closed rings from a multipolygon's member ways: joined end to end where they share an
    /// end node (reversed as needed); ways with a missing node, and chains that never close,
    /// are dropped.
    fn assemble(&mut self, members: &[&Way]) -> Rings {
        let mut open: Vec<Vec<i64>> = Vec::new();
        let mut rings: Vec<Vec<i64>> = Vec::new();
        for w in members {
            if w.refs.len() < 2 {
                continue;
            }
            if w.refs.first() == w.refs.last() {
                rings.push(w.refs.clone());
            } else {
                open.push(w.refs.clone());
            }
        }
        while let Some(mut chain) = open.pop() {
            while let (Some(&first), Some(&end)) = (chain.first(), chain.last()) {
                if first == end {
                    rings.push(chain);
                    break;
                }
                let Some(k) = open
                    .iter()
                    .position(|w| w.first() == Some(&end) || w.last() == Some(&end))
                else {
                    break;
                };
                let mut next = open.swap_remove(k);
                if next.first() != Some(&end) {
                    next.reverse();
                }
                chain.extend_from_slice(&next[1..]);
            }
        }
        rings
            .into_iter()
            .filter_map(|refs| refs.iter().map(|&r| self.xy(r)).collect::<Option<Vec<_>>>())
            .filter(|r| r.len() >= 4)
            .collect()
    }
}

/// The passable cell nearest the grid's centre, where the team sets up.
pub fn default_base(raster: &Raster) -> Option<Cell> {
    let dims = raster.dims;
    let (cx, cy) = (f64::from(dims.width) / 2.0, f64::from(dims.height) / 2.0);
    (0..dims.cells())
        .filter(|&i| !raster.cells[i].blocks_ground())
        .min_by(|&a, &b| {
            let d = |i: usize| {
                let c = dims.cell(i);
                (f64::from(c.x) - cx).hypot(f64::from(c.y) - cy)
            };
            d(a).total_cmp(&d(b)).then(a.cmp(&b))
        })
        .map(|i| dims.cell(i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_supercover_line_is_four_connected_and_ends_where_it_should() {
        for (a, b) in [
            ((0.2, 0.1), (5.7, 3.2)),
            ((4.0, 4.0), (0.0, 0.0)),
            ((0.0, 3.4), (0.0, -2.0)),
        ] {
            let cells = supercover(a, b);
            assert_eq!(cells[0], (a.0.round() as i64, a.1.round() as i64));
            assert_eq!(
                *cells.last().unwrap_or(&(0, 0)),
                (b.0.round() as i64, b.1.round() as i64)
            );
            for w in cells.windows(2) {
                let d = (w[0].0 - w[1].0).abs() + (w[0].1 - w[1].1).abs();
                assert_eq!(d, 1, "{cells:?}");
            }
        }
    }

    #[test]
    fn even_odd_makes_holes_and_area_subtracts_them() {
        let square = |s: f64| vec![(0.0, 0.0), (s, 0.0), (s, s), (0.0, s), (0.0, 0.0)];
        let hole: Vec<(f64, f64)> = square(2.0)
            .iter()
            .map(|&(x, y)| (x + 4.0, y + 4.0))
            .collect();
        let rings = vec![square(10.0), hole];
        assert!(inside(&rings, 1.0, 1.0));
        assert!(!inside(&rings, 5.0, 5.0));
        assert!((area(&rings) - 96.0).abs() < 1e-9);
        assert!((area(&vec![square(3.0)]) - 9.0).abs() < 1e-9);
    }
}
