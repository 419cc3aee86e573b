//! The picture as KML 2.2 (Google Earth, ATAK's importer).

use std::collections::BTreeSet;

use kml::types::{
    AltitudeMode, Coord, Element, Folder, Geometry as KGeometry, LineString, LineStyle, LinearRing,
    MultiGeometry, Placemark, Point as KPoint, PolyStyle, Polygon, Style,
};
use kml::{Kml, KmlDocument, KmlVersion};

use super::layers::*;
use crate::outputs::geo::{GeoFrame, LatLonDeg};
use crate::outputs::view::MissionView;

pub(super) fn coord(p: LatLonDeg) -> Coord {
    Coord::new(r7(p.lon), r7(p.lat), None)
}

pub(super) fn kml_ring(r: &Ring) -> LinearRing {
    LinearRing {
        coords: r.iter().copied().map(coord).collect(),
        tessellate: true,
        altitude_mode: AltitudeMode::ClampToGround,
        ..Default::default()
    }
}

pub(super) fn kml_polygons(polys: &[GeoPolygon]) -> KGeometry {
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

pub(super) fn kml_point(p: LatLonDeg) -> KGeometry {
    KGeometry::Point(KPoint::from(coord(p)))
}

pub(super) fn text_el(name: &str, content: impl Into<String>) -> Element {
    Element {
        name: name.to_owned(),
        content: Some(content.into()),
        ..Default::default()
    }
}

/// `<ExtendedData>` with one `<Data name="..."><value>` per pair: the machine-readable
/// properties, as GeoJSON has them.
pub(super) fn extended_data(pairs: &[(&str, String)]) -> Element {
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
pub(super) fn placemark(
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

pub(super) fn folder(name: &str, elements: Vec<Kml>) -> Kml {
    Kml::Folder(Folder {
        name: Some(name.to_owned()),
        elements,
        ..Default::default()
    })
}

pub(super) fn style(id: String, rgb: [u8; 3], fill_alpha: u8) -> Kml {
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
