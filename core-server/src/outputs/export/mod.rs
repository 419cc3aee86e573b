//! The mission picture in the files incident commanders' tools read: GeoJSON (RFC 7946: CalTopo
//! and SARTopo, QGIS, geojson.io), GPX 1.1 (handhelds, gpsbabel) and KML 2.2 (Google Earth,
//! ATAK's importer); and the ICS 214 activity log and ICS 204 assignment list as CSV
//! ([`ics`], from the mission's log rather than the layers below).
//!
//! Each export is a pure function of one [`MissionView`](crate::outputs::view::MissionView) and the mission's [`GeoFrame`](crate::outputs::geo::GeoFrame), so the
//! HTTP layer captures under the lock and renders outside it. All three draw from one set of
//! layers, computed once per call, so they cannot disagree about where a sector or a find is:
//!
//! - sectors: each agent's cells as polygons ([`outline`](crate::outputs::outline::outline)), with POA, POD and POS
//!   ([`MissionView::sectors`](crate::outputs::view::MissionView::sectors)); "Sector A" is agent 1's, "Sector B" agent 2's, and so on, so a
//!   name keeps meaning the same team across exports;
//! - survivors: confirmed finds at their cell centre, with time, confirming agents and MGRS;
//! - pending: cells with unconfirmed positive detections (where to look again);
//! - tracks: where each agent has been (cell centres, timed by [`MissionView::wall_ms`](crate::outputs::view::MissionView::wall_ms));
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

mod geojson;
mod gpx;
pub mod ics;
mod kml;
mod layers;
#[cfg(test)]
mod tests;

pub use geojson::geojson;
pub use gpx::gpx;
pub use kml::kml;
pub use layers::ExportError;
