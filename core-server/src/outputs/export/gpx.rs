//! The picture as GPX 1.1 (handhelds, gpsbabel): a track per agent, a waypoint per survivor.

use super::layers::*;
use crate::outputs::geo::{GeoFrame, LatLonDeg};
use crate::outputs::view::MissionView;

pub(super) fn gpx_point(p: LatLonDeg) -> gpx::Waypoint {
    gpx::Waypoint::new(geo_types::Point::new(r7(p.lon), r7(p.lat)))
}

pub(super) fn gpx_time(ms: u64) -> Option<gpx::Time> {
    date_time(ms).map(gpx::Time::from)
}

/// GPX 1.1: one track per agent (`agent N (kind)`, points timed on the capture's clock, see
/// [`MissionView::wall_ms`]) and a waypoint per confirmed survivor.
pub fn gpx(view: &MissionView, frame: &GeoFrame) -> Result<String, ExportError> {
    let layers = Layers::of(view, frame);
    let mut doc = gpx::Gpx {
        version: gpx::GpxVersion::Gpx11,
        creator: Some("xface-core".to_owned()),
        ..Default::default()
    };
    doc.metadata = Some(gpx::Metadata {
        name: Some(format!("X-FACE mission {}", view.status.scenario)),
        description: Some(format!(
            "{} confirmed survivors, {} pending detections, {} agent tracks at {:.0} s mission time",
            layers.survivors.len(),
            layers.pending.len(),
            layers.tracks.len(),
            view.status.sim_time_s
        )),
        time: gpx_time(view.captured_ms),
        ..Default::default()
    });
    for s in &layers.survivors {
        let mut w = gpx_point(s.at);
        w.name = Some(format!("Survivor {}", s.number));
        w.time = s.time_s.and_then(|t| gpx_time(view.wall_ms(t)));
        w.description = Some(survivor_text(s));
        w.symbol = Some("Flag, Red".to_owned());
        w.type_ = Some("survivor".to_owned());
        doc.waypoints.push(w);
    }
    for t in &layers.tracks {
        let mut segment = gpx::TrackSegment::new();
        for &(t_s, _, at) in &t.points {
            let mut w = gpx_point(at);
            w.time = gpx_time(view.wall_ms(t_s));
            segment.points.push(w);
        }
        let mut track = gpx::Track::new();
        track.name = Some(agent_label(t.agent, t.kind));
        track.type_ = kind_str(t.kind).map(str::to_owned);
        track.segments.push(segment);
        doc.tracks.push(track);
    }
    let mut buf = Vec::new();
    gpx::write(&doc, &mut buf)?;
    Ok(String::from_utf8(buf)?)
}
