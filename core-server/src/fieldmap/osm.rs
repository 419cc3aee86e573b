//! OpenStreetMap data as the importer needs it: node positions, and the ways and relations
//! whose tags can matter (buildings, damage, roads, water, coastline), read from PBF or XML.
//!
//! Everything else is dropped while reading, so a country extract costs little memory. With a
//! bbox, only nodes within it (and a margin, so that a building on its edge keeps its shape)
//! are kept.

use std::collections::HashMap;
use std::io::BufRead;

use super::error::ImportError;

/// A point in WGS84 degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deg {
    pub lat: f64,
    pub lon: f64,
}

/// `W, S, E, N` in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bbox {
    pub west: f64,
    pub south: f64,
    pub east: f64,
    pub north: f64,
}

impl Bbox {
    pub fn contains(&self, p: Deg) -> bool {
        (self.south..=self.north).contains(&p.lat) && (self.west..=self.east).contains(&p.lon)
    }

    /// The bbox grown by `deg` on every side.
    pub fn grown(&self, deg: f64) -> Bbox {
        Bbox {
            west: self.west - deg,
            south: self.south - deg,
            east: self.east + deg,
            north: self.north + deg,
        }
    }
}

pub type Tags = Vec<(String, String)>;

/// A way's node ids and tags.
#[derive(Clone, Debug, PartialEq)]
pub struct Way {
    pub refs: Vec<i64>,
    pub tags: Tags,
}

/// A relation's way members (`role`, way id) and tags; node and relation members are dropped.
#[derive(Clone, Debug, PartialEq)]
pub struct Relation {
    pub ways: Vec<(String, i64)>,
    pub tags: Tags,
}

/// A polygon given by its coordinates (a GeoJSON building footprint): rings, outer and inner.
#[derive(Clone, Debug, PartialEq)]
pub struct Area {
    pub rings: Vec<Vec<Deg>>,
    pub tags: Tags,
}

/// What was read.
#[derive(Debug, Default)]
pub struct Osm {
    pub nodes: HashMap<i64, Deg>,
    pub ways: HashMap<i64, Way>,
    pub relations: Vec<Relation>,
    /// Footprints from GeoJSON layers (`--geojson`).
    pub areas: Vec<Area>,
    /// Nodes read in all, kept or not (a file with none is no map).
    pub nodes_seen: u64,
}

/// Whether a set of tags can matter to the importer (the others are dropped while reading).
pub fn wanted(tags: &[(String, String)]) -> bool {
    tags.iter().any(|(k, _)| {
        k == "building"
            || k == "highway"
            || k == "natural"
            || k == "waterway"
            || k == "water"
            || k == "landuse"
            || k == "ruins"
            || k == "damage"
            || k.starts_with("damage:")
            || k.ends_with(":damage")
            || k.ends_with(":building")
    })
}

pub fn tag<'a>(tags: &'a [(String, String)], key: &str) -> Option<&'a str> {
    tags.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
}

/// The format of an input file, from its first bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Pbf,
    Xml,
}

/// PBF files open with a 4-byte length and a `BlobHeader` naming `OSMHeader`; XML with `<?xml`
/// or `<osm` (after a byte-order mark or white space).
pub fn sniff(head: &[u8]) -> Option<Format> {
    if head.len() >= 16
        && head[..64.min(head.len())]
            .windows(9)
            .any(|w| w == b"OSMHeader")
    {
        return Some(Format::Pbf);
    }
    let text = head.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(head);
    let start = text.iter().position(|b| !b.is_ascii_whitespace())?;
    let text = &text[start..];
    (text.starts_with(b"<?xml") || text.starts_with(b"<osm")).then_some(Format::Xml)
}

/// Reads an OSM PBF file.
pub fn read_pbf(path: &std::path::Path, keep: Option<Bbox>) -> Result<Osm, ImportError> {
    let bad = |e: osmpbf::Error| ImportError::Osm {
        path: path.display().to_string(),
        reason: format!("not a readable OSM PBF file (truncated or corrupt?): {e}"),
    };
    let reader = osmpbf::ElementReader::from_path(path).map_err(bad)?;
    let mut osm = Osm::default();
    let owned = |tags: &mut dyn Iterator<Item = (&str, &str)>| -> Tags {
        tags.map(|(k, v)| (k.to_owned(), v.to_owned())).collect()
    };
    reader
        .for_each(|element| match element {
            osmpbf::Element::Node(n) => osm.add_node(n.id(), n.lat(), n.lon(), keep),
            osmpbf::Element::DenseNode(n) => osm.add_node(n.id(), n.lat(), n.lon(), keep),
            osmpbf::Element::Way(w) => {
                let tags = owned(&mut w.tags());
                if wanted(&tags) {
                    let refs = w.refs().collect();
                    osm.ways.insert(w.id(), Way { refs, tags });
                }
            }
            osmpbf::Element::Relation(r) => {
                let tags = owned(&mut r.tags());
                if wanted(&tags) {
                    let ways = r
                        .members()
                        .filter(|m| m.member_type == osmpbf::RelMemberType::Way)
                        .map(|m| (m.role().unwrap_or("").to_owned(), m.member_id))
                        .collect();
                    osm.relations.push(Relation { ways, tags });
                }
            }
        })
        .map_err(bad)?;
    Ok(osm)
}

/// Reads an OSM XML file (`.osm`, as JOSM and the API write it).
pub fn read_xml(
    path: &std::path::Path,
    input: impl BufRead,
    keep: Option<Bbox>,
) -> Result<Osm, ImportError> {
    use quick_xml::events::Event;
    let bad = |reason: String| ImportError::Osm {
        path: path.display().to_string(),
        reason,
    };
    let mut reader = quick_xml::Reader::from_reader(input);
    let mut buf = Vec::new();
    let mut osm = Osm::default();
    let mut root = false;
    // The element being read.
    let mut current: Option<Element> = None;
    loop {
        let event = reader
            .read_event_into(&mut buf)
            .map_err(|e| bad(format!("not well-formed OSM XML: {e}")))?;
        let (start, empty) = match &event {
            Event::Start(e) => (Some(e.clone()), false),
            Event::Empty(e) => (Some(e.clone()), true),
            Event::End(e) => {
                let name = e.name();
                if matches!(name.as_ref(), b"way" | b"relation" | b"node") {
                    osm.finish(current.take());
                }
                buf.clear();
                continue;
            }
            Event::Eof => break,
            _ => (None, false),
        };
        if let Some(e) = start {
            let attr = |key: &[u8]| -> Option<String> {
                e.attributes()
                    .flatten()
                    .find(|a| a.key.as_ref() == key)
                    .and_then(|a| {
                        a.normalized_value(quick_xml::XmlVersion::Implicit1_0)
                            .ok()
                            .map(|v| v.into_owned())
                    })
            };
            let number = |key: &[u8]| -> Result<f64, ImportError> {
                attr(key)
                    .and_then(|v| v.parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        bad(format!(
                            "element <{}> without a numeric `{}`",
                            String::from_utf8_lossy(e.name().as_ref()),
                            String::from_utf8_lossy(key)
                        ))
                    })
            };
            match e.name().as_ref() {
                b"osm" => root = true,
                b"node" => {
                    let id = number(b"id")? as i64;
                    let (lat, lon) = (number(b"lat")?, number(b"lon")?);
                    osm.add_node(id, lat, lon, keep);
                    current = Some(Element::new(Kind::Node, id));
                }
                b"way" => {
                    let id = number(b"id")? as i64;
                    current = Some(Element::new(Kind::Way, id));
                }
                b"relation" => {
                    let id = number(b"id")? as i64;
                    current = Some(Element::new(Kind::Relation, id));
                }
                b"nd" => {
                    if let Some(el) = current.as_mut() {
                        el.refs.push(number(b"ref")? as i64);
                    }
                }
                b"member" => {
                    if let Some(el) = current.as_mut()
                        && attr(b"type").as_deref() == Some("way")
                    {
                        let member = (attr(b"role").unwrap_or_default(), number(b"ref")? as i64);
                        el.members.push(member);
                    }
                }
                b"tag" => {
                    if let (Some(el), Some(k), Some(v)) = (current.as_mut(), attr(b"k"), attr(b"v"))
                    {
                        el.tags.push((k, v));
                    }
                }
                _ => {}
            }
            if empty && matches!(e.name().as_ref(), b"way" | b"relation" | b"node") {
                osm.finish(current.take());
            }
        }
        buf.clear();
    }
    if !root {
        return Err(bad("no <osm> element: not an OSM XML file".into()));
    }
    Ok(osm)
}

/// Reads a GeoJSON layer of building footprints (a FeatureCollection of Polygon and
/// MultiPolygon features, such as a Copernicus EMS grading layer's `builtUpA`): each feature's
/// properties become its tags (`damage_gra` and the rest, numbers and booleans written out),
/// with `building=yes` where none says what it is. Other geometries are skipped.
pub fn read_geojson(path: &std::path::Path, text: &str) -> Result<Vec<Area>, ImportError> {
    use geojson::{GeoJson, GeometryValue, Position};
    let bad = |reason: String| ImportError::Osm {
        path: path.display().to_string(),
        reason,
    };
    let parsed: GeoJson = text
        .parse()
        .map_err(|e| bad(format!("not a GeoJSON file: {e}")))?;
    let features = match parsed {
        GeoJson::FeatureCollection(fc) => fc.features,
        GeoJson::Feature(f) => vec![f],
        GeoJson::Geometry(_) => {
            return Err(bad(
                "a bare geometry: expected features with properties".into()
            ));
        }
    };
    let ring = |r: &Vec<Position>| -> Option<Vec<Deg>> {
        r.iter()
            .map(|p| match p.as_slice() {
                [lon, lat, ..] if lon.is_finite() && lat.is_finite() => Some(Deg {
                    lat: *lat,
                    lon: *lon,
                }),
                _ => None,
            })
            .collect()
    };
    let mut areas = Vec::new();
    for f in features {
        let mut tags: Tags = f
            .properties
            .iter()
            .flatten()
            .filter_map(|(k, v)| {
                let v = match v {
                    serde_json::Value::String(s) => s.clone(),
                    serde_json::Value::Number(n) => n.to_string(),
                    serde_json::Value::Bool(b) => b.to_string(),
                    _ => return None,
                };
                Some((k.clone(), v))
            })
            .collect();
        if !tags.iter().any(|(k, _)| k == "building") {
            tags.push(("building".into(), "yes".into()));
        }
        let polygons = match f.geometry.map(|g| g.value) {
            Some(GeometryValue::Polygon { coordinates }) => vec![coordinates],
            Some(GeometryValue::MultiPolygon { coordinates }) => coordinates,
            _ => continue,
        };
        for polygon in polygons {
            let rings: Option<Vec<Vec<Deg>>> = polygon.iter().map(ring).collect();
            let Some(rings) = rings.filter(|r| r.first().is_some_and(|o| o.len() >= 4)) else {
                return Err(bad(
                    "a polygon with a bad position or fewer than 4 points".into()
                ));
            };
            areas.push(Area {
                rings,
                tags: tags.clone(),
            });
        }
    }
    Ok(areas)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Node,
    Way,
    Relation,
}

/// An XML element being read: its node refs (a way), way members (a relation) and tags.
struct Element {
    kind: Kind,
    id: i64,
    refs: Vec<i64>,
    members: Vec<(String, i64)>,
    tags: Tags,
}

impl Element {
    fn new(kind: Kind, id: i64) -> Self {
        Self {
            kind,
            id,
            refs: Vec::new(),
            members: Vec::new(),
            tags: Vec::new(),
        }
    }
}

impl Osm {
    fn add_node(&mut self, id: i64, lat: f64, lon: f64, keep: Option<Bbox>) {
        self.nodes_seen += 1;
        let p = Deg { lat, lon };
        if keep.is_none_or(|b| b.contains(p)) {
            self.nodes.insert(id, p);
        }
    }

    fn finish(&mut self, element: Option<Element>) {
        let Some(el) = element else {
            return;
        };
        if !wanted(&el.tags) {
            return;
        }
        match el.kind {
            Kind::Node => {}
            Kind::Way => {
                let way = Way {
                    refs: el.refs,
                    tags: el.tags,
                };
                self.ways.insert(el.id, way);
            }
            Kind::Relation => self.relations.push(Relation {
                ways: el.members,
                tags: el.tags,
            }),
        }
    }

    /// A way's points, in order; `None` where a node is missing (outside the kept area).
    pub fn points(&self, way: &Way) -> Vec<Option<Deg>> {
        way.refs
            .iter()
            .map(|r| self.nodes.get(r).copied())
            .collect()
    }
}
