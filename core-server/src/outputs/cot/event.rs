//! Pure builders: one piece of a mission view as one CoT 2.0 `<event>` (XML written and
//! escaped by `quick-xml`), with the uids, callsigns, colours and stale times TAK tools read.

use std::io;

use geographiclib_rs::{Geodesic, InverseGeodesic};
use quick_xml::Writer;
use quick_xml::events::BytesText;
use xface_protocol::picture::grid::Cell;
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{AgentStatus, Confirmation, Find, FindState};

use super::target::*;
use crate::operation::board::TrackPoint;
use crate::outputs::geo::{CellMgrs, GeoFrame, LatLonDeg};
use crate::outputs::view::SectorSummary;

/// CoT's value for an unknown height or error ("9999999.0" in every TAK tool).
pub const UNKNOWN: f64 = 9_999_999.0;
/// Sectors are re-allocated every few seconds; 5 min keeps a map readable through a link
/// outage without showing a long-gone allocation for long.
pub const SECTOR_STALE_MS: u64 = 5 * 60_000;
/// A find stays on the map for a day: it matters long after it was reported.
pub const SURVIVOR_STALE_MS: u64 = 24 * 3_600_000;
/// An agent goes stale after three missed sends, but never sooner than this.
pub const AGENT_MIN_STALE_MS: u64 = 30_000;

/// ISO-8601 UTC with milliseconds and `Z` (`2024-02-29T12:00:00.000Z`), the form every TAK
/// tool parses. Times past the year 9999 are written as its last millisecond, since a
/// four-digit year is all ISO-8601's basic form allows.
pub fn iso8601_ms(ms: u64) -> String {
    // 9999-12-31T23:59:59.999Z: the last instant four year digits can name.
    const MAX_MS: u64 = 253_402_300_799_999;
    let nanos = i128::from(ms.min(MAX_MS)) * 1_000_000;
    let t = time::OffsetDateTime::from_unix_timestamp_nanos(nanos)
        .unwrap_or(time::OffsetDateTime::UNIX_EPOCH);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute(),
        t.second(),
        t.millisecond()
    )
}

/// A mission time in seconds as `HH:MM:SS` (hours may pass 24).
pub(super) fn hms(t_s: f64) -> String {
    let t = if t_s.is_finite() { t_s.max(0.0) } else { 0.0 } as u64;
    format!("{:02}:{:02}:{:02}", t / 3600, t / 60 % 60, t % 60)
}

/// What every builder needs: where the grid lies, whose mission it is, and when "now" is.
#[derive(Clone, Copy, Debug)]
pub struct EventContext<'a> {
    pub frame: &'a GeoFrame,
    /// The scenario's name, as in `/status`.
    pub scenario: &'a str,
    /// Wall-clock time of the event (ms since the Unix epoch).
    pub now_ms: u64,
}

/// The CoT type of an agent kind.
pub fn agent_type(kind: AgentKind) -> &'static str {
    match kind {
        // Friendly ground unit, combat (the ATAK default for a person with a radio).
        AgentKind::Responder => "a-f-G-U-C",
        // Friendly air, military, rotary wing, quad-rotor (MIL-STD-2525 "H-Q": a drone).
        AgentKind::Drone => "a-f-A-M-H-Q",
        // MIL-STD-2525 has no "robot"; ground equipment, vehicle, unmanned, robotic
        // ("G-E-V-U-R") is its unmanned ground vehicle, which is what a search robot is.
        AgentKind::Robot => "a-f-G-E-V-U-R",
    }
}

/// A scenario name made safe for a uid: uids are compared as strings and end up in file
/// names on some TAK servers, so anything but `[A-Za-z0-9._-]` becomes `_`.
pub(super) fn uid_part(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

pub fn agent_uid(scenario: &str, id: u32) -> String {
    format!("xface-{}-agent-{id}", uid_part(scenario))
}

pub fn survivor_uid(scenario: &str, cell: Cell) -> String {
    format!(
        "xface-{}-survivor-{}-{}",
        uid_part(scenario),
        cell.x,
        cell.y
    )
}

pub fn sector_uid(scenario: &str, agent: u32, k: usize) -> String {
    format!("xface-{}-sector-{agent}-{k}", uid_part(scenario))
}

/// The callsign a TAK map labels an agent with.
pub fn agent_callsign(scenario: &str, kind: AgentKind, id: u32) -> String {
    format!("XF-{scenario}-{}-{id}", kind.as_str())
}

/// One of ATAK's team colours (the `__group` names a TAK client knows) and its ARGB value,
/// so an agent's icon and its sector's outline share a colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TeamColour {
    pub name: &'static str,
    pub argb: u32,
}

/// Ordered so neighbouring ids get colours that are easy to tell apart on a map.
pub(super) const TEAM_COLOURS: [TeamColour; 14] = [
    TeamColour {
        name: "Cyan",
        argb: 0xFF00_FFFF,
    },
    TeamColour {
        name: "Yellow",
        argb: 0xFFFF_FF00,
    },
    TeamColour {
        name: "Magenta",
        argb: 0xFFFF_00FF,
    },
    TeamColour {
        name: "Green",
        argb: 0xFF00_FF00,
    },
    TeamColour {
        name: "Orange",
        argb: 0xFFFF_7700,
    },
    TeamColour {
        name: "Blue",
        argb: 0xFF00_00FF,
    },
    TeamColour {
        name: "Red",
        argb: 0xFFFF_0000,
    },
    TeamColour {
        name: "Purple",
        argb: 0xFF7F_007F,
    },
    TeamColour {
        name: "Teal",
        argb: 0xFF00_7F7F,
    },
    TeamColour {
        name: "Maroon",
        argb: 0xFF7F_0000,
    },
    TeamColour {
        name: "Dark Green",
        argb: 0xFF00_7F00,
    },
    TeamColour {
        name: "Brown",
        argb: 0xFFA0_714F,
    },
    TeamColour {
        name: "Dark Blue",
        argb: 0xFF00_007F,
    },
    TeamColour {
        name: "White",
        argb: 0xFFFF_FFFF,
    },
];

/// The team colour of an agent id.
pub fn team_colour(agent: u32) -> TeamColour {
    TEAM_COLOURS[agent as usize % TEAM_COLOURS.len()]
}

/// CoT writes colours as the ARGB bits read as a signed 32-bit integer (Java's `int`).
pub(super) fn argb_value(argb: u32) -> String {
    (argb as i32).to_string()
}

/// Red, for survivor markers (ATAK's spot-map red).
pub(super) const SURVIVOR_ARGB: u32 = 0xFFFF_0000;
/// Sector fills are translucent so the map shows through.
pub(super) const FILL_ALPHA: u32 = 0x40;

pub(super) fn deg(v: f64) -> String {
    // 7 decimals is about 1 cm: finer than any cell, coarser than noise.
    format!("{v:.7}")
}

pub(super) fn metres(v: f64) -> String {
    format!("{v:.1}")
}

/// The circular error of a cell position: the agent is somewhere in the cell, so the radius
/// that surely holds it is half the cell's diagonal.
pub(super) fn cell_ce(frame: &GeoFrame) -> f64 {
    frame.cell_m() * std::f64::consts::FRAC_1_SQRT_2
}

pub(super) type Xml = Writer<Vec<u8>>;

/// Writes the `<event>` envelope and `<point>`, then lets `detail` fill `<detail>`.
// Each argument is one attribute of the envelope; a struct for them would only be unpacked.
#[allow(clippy::too_many_arguments)]
pub(super) fn event(
    uid: &str,
    kind: &str,
    how: &str,
    ctx: &EventContext<'_>,
    stale_ms: u64,
    point: LatLonDeg,
    ce: f64,
    detail: impl FnOnce(&mut Xml) -> io::Result<()>,
) -> Result<String, CotError> {
    let now = iso8601_ms(ctx.now_ms);
    let stale = iso8601_ms(ctx.now_ms.saturating_add(stale_ms));
    let mut w = Writer::new(Vec::with_capacity(1024));
    w.create_element("event")
        .with_attributes([
            ("version", "2.0"),
            ("uid", uid),
            ("type", kind),
            ("time", now.as_str()),
            ("start", now.as_str()),
            ("stale", stale.as_str()),
            ("how", how),
        ])
        .write_inner_content(|w| {
            let (lat, lon) = (deg(point.lat), deg(point.lon));
            let (hae, ce, le) = (metres(UNKNOWN), metres(ce), metres(UNKNOWN));
            w.create_element("point")
                .with_attributes([
                    ("lat", lat.as_str()),
                    ("lon", lon.as_str()),
                    ("hae", hae.as_str()),
                    ("ce", ce.as_str()),
                    ("le", le.as_str()),
                ])
                .write_empty()?;
            w.create_element("detail").write_inner_content(detail)?;
            Ok(())
        })?;
    // quick-xml writes only what it is given, and it is given `&str`s: always UTF-8.
    String::from_utf8(w.into_inner())
        .map_err(|e| CotError::Xml(io::Error::new(io::ErrorKind::InvalidData, e)))
}

pub(super) fn empty(w: &mut Xml, name: &str, attrs: &[(&str, &str)]) -> io::Result<()> {
    w.create_element(name)
        .with_attributes(attrs.iter().copied())
        .write_empty()?;
    Ok(())
}

pub(super) fn text(w: &mut Xml, name: &str, body: &str) -> io::Result<()> {
    w.create_element(name)
        .write_text_content(BytesText::new(body))?;
    Ok(())
}

/// Course (degrees true) and speed (m/s) over the agent's last move, if it has moved.
pub(super) fn course_speed(frame: &GeoFrame, track: &[TrackPoint]) -> Option<(f64, f64)> {
    let [.., a, b] = track else {
        return None;
    };
    let (pa, pb) = (frame.cell_centre(a.cell), frame.cell_centre(b.cell));
    let (dist, azimuth, _, _): (f64, f64, f64, f64) =
        Geodesic::wgs84().inverse(pa.lat, pa.lon, pb.lat, pb.lon);
    let dt = b.t_s - a.t_s;
    // Mission seconds, not wall seconds: in an accelerated simulation this is still the
    // speed on the ground.
    let speed = if dt > 0.0 && dist.is_finite() {
        dist / dt
    } else {
        0.0
    };
    Some((azimuth.rem_euclid(360.0), speed))
}

/// An agent's position report: its kind's type, `how="m-g"`, callsign, team, battery, track
/// and a remark on its link and its next target.
pub fn agent_event(
    ctx: &EventContext<'_>,
    agent: &AgentStatus,
    track: &[TrackPoint],
    stale_ms: u64,
) -> Result<String, CotError> {
    let frame = ctx.frame;
    let uid = agent_uid(ctx.scenario, agent.id);
    let callsign = agent_callsign(ctx.scenario, agent.kind, agent.id);
    let team = team_colour(agent.id);
    let battery = (agent.battery.clamp(0.0, 1.0) * 100.0).round() as u8;
    let link = if agent.active {
        format!(
            "link ok: heard {:.1} s ago, {:.0} % of reports arrived",
            agent.last_seen_s,
            agent.comm_success_rate.clamp(0.0, 1.0) * 100.0
        )
    } else {
        format!("link LOST: last heard {:.0} s ago", agent.last_seen_s)
    };
    let target = match agent.next_target {
        Some(c) => format!(
            "next target {} (cell {},{})",
            frame.mgrs(c).unwrap_or_else(|| "(no MGRS)".into()),
            c.x,
            c.y
        ),
        None => "no target".into(),
    };
    let remarks = format!(
        "{} {}; battery {battery} %; {link}; {target}; sector {} cells; at {} (cell {},{})",
        agent.kind.as_str(),
        agent.id,
        agent.sector_size,
        frame
            .mgrs(agent.position)
            .unwrap_or_else(|| "(no MGRS)".into()),
        agent.position.x,
        agent.position.y,
    );
    let motion = course_speed(frame, track);
    event(
        &uid,
        agent_type(agent.kind),
        "m-g",
        ctx,
        stale_ms,
        frame.cell_centre(agent.position),
        cell_ce(frame),
        |w| {
            empty(w, "contact", &[("callsign", &callsign)])?;
            empty(
                w,
                "__group",
                &[("name", team.name), ("role", "Team Member")],
            )?;
            empty(w, "status", &[("battery", &battery.to_string())])?;
            if let Some((course, speed)) = motion {
                let (course, speed) = (format!("{course:.1}"), format!("{speed:.2}"));
                empty(w, "track", &[("course", &course), ("speed", &speed)])?;
            }
            text(w, "remarks", &remarks)
        },
    )
}

/// A confirmed survivor: a red spot marker (`b-m-p-s-m`, `how="h-e"`: confirmed by the
/// team's scans, which a person then acts on), numbered in confirmation order, a day stale.
/// `confirmed_ms` is the wall time of the confirmation ([`crate::outputs::view::MissionView::wall_ms`]).
pub fn survivor_event(
    ctx: &EventContext<'_>,
    number: usize,
    confirmation: &Confirmation,
    confirmed_ms: u64,
) -> Result<String, CotError> {
    let frame = ctx.frame;
    let c = confirmation.cell;
    let uid = survivor_uid(ctx.scenario, c);
    let callsign = format!("Survivor {number}");
    let finders = if confirmation.agents.is_empty() {
        "no agent recorded".to_owned()
    } else {
        let ids: Vec<String> = confirmation.agents.iter().map(u32::to_string).collect();
        format!("agents {}", ids.join(", "))
    };
    let remarks = format!(
        "Survivor {number} confirmed by the sensors {} (mission time {}) by {finders} at {} \
         (cell {},{}); not yet verified by a person",
        iso8601_ms(confirmed_ms),
        hms(confirmation.time_s),
        frame.mgrs(c).unwrap_or_else(|| "(no MGRS)".into()),
        c.x,
        c.y
    );
    let marker = SpotMarker {
        how: "h-e",
        stale_ms: SURVIVOR_STALE_MS,
        argb: SURVIVOR_ARGB,
    };
    spot_marker(ctx, &uid, c, &marker, &callsign, &remarks)
}

/// How a find's spot marker (`b-m-p-s-m`) is drawn.
pub(super) struct SpotMarker {
    pub(super) how: &'static str,
    pub(super) stale_ms: u64,
    pub(super) argb: u32,
}

/// A find's spot marker at `cell`'s centre: callsign, colour, icon and remarks.
pub(super) fn spot_marker(
    ctx: &EventContext<'_>,
    uid: &str,
    cell: Cell,
    marker: &SpotMarker,
    callsign: &str,
    remarks: &str,
) -> Result<String, CotError> {
    let colour = argb_value(marker.argb);
    let icon = format!("COT_MAPPING_SPOTMAP/b-m-p-s-m/{colour}");
    event(
        uid,
        "b-m-p-s-m",
        marker.how,
        ctx,
        marker.stale_ms,
        ctx.frame.cell_centre(cell),
        cell_ce(ctx.frame),
        |w| {
            empty(w, "contact", &[("callsign", callsign)])?;
            empty(w, "color", &[("argb", &colour)])?;
            empty(w, "usericon", &[("iconsetpath", &icon)])?;
            text(w, "remarks", remarks)
        },
    )
}

/// A find a person verified: green, a day stale.
pub(super) const VERIFIED_ARGB: u32 = 0xFF00_B050;
/// A find the commander rejected: grey, an hour stale (then it leaves the maps).
pub(super) const REJECTED_ARGB: u32 = 0xFF90_9090;
pub const REJECTED_STALE_MS: u64 = 3_600_000;

/// A find a person settled, under the uid its pending and confirmed markers had (so the
/// marker turns green, or grey): `how="h-e"` (a person's word), callsign and remarks saying
/// who, when and on what evidence. `None` for a find not settled by a person.
pub fn verdict_event(ctx: &EventContext<'_>, find: &Find) -> Option<Result<String, CotError>> {
    let v = find.verdict.as_ref()?;
    let frame = ctx.frame;
    let c = find.cell;
    let (callsign, what, marker) = match find.state {
        FindState::Verified => (
            "Survivor (verified)".to_owned(),
            "VERIFIED: someone is there",
            SpotMarker {
                how: "h-e",
                stale_ms: SURVIVOR_STALE_MS,
                argb: VERIFIED_ARGB,
            },
        ),
        FindState::Rejected => (
            "No survivor (rejected)".to_owned(),
            "REJECTED: nobody there, a false alarm",
            SpotMarker {
                how: "h-e",
                stale_ms: REJECTED_STALE_MS,
                argb: REJECTED_ARGB,
            },
        ),
        FindState::Pending | FindState::Confirmed => return None,
    };
    let note = if v.note.is_empty() {
        String::new()
    } else {
        format!(" ({})", v.note)
    };
    let remarks = format!(
        "{what}; by {} at {} (mission time {}){note}; {} positive(s) in {} scan(s) at {} (cell {},{})",
        v.by,
        iso8601_ms(v.at_ms),
        hms(v.time_s),
        find.positives,
        find.scans,
        frame.mgrs(c).unwrap_or_else(|| "(no MGRS)".into()),
        c.x,
        c.y
    );
    let uid = survivor_uid(ctx.scenario, c);
    Some(spot_marker(ctx, &uid, c, &marker, &callsign, &remarks))
}

/// A pending find's posterior moves by this much (per mille) before it is sent again.
pub(super) const PENDING_RESEND_PERMILLE: i64 = 50;
/// Pending finds: amber, short-lived (an update or a delete follows while the core streams).
pub(super) const PENDING_ARGB: u32 = 0xFFFF_A000;
pub const PENDING_STALE_MS: u64 = 3_600_000;

/// A pending find: an amber spot marker under the uid its confirmation will take (so the
/// marker turns red when confirmed), labelled with its posterior, `how="m-f"` (fused from
/// sensor readings, not yet confirmed).
pub fn pending_event(ctx: &EventContext<'_>, find: &Find) -> Result<String, CotError> {
    let frame = ctx.frame;
    let c = find.cell;
    let uid = survivor_uid(ctx.scenario, c);
    let callsign = format!("Possible survivor P {:.0}%", 100.0 * find.posterior);
    let remarks = format!(
        "Pending find (not confirmed): P(survivor) {:.1} % from {} positive(s) in {} scan(s), \
         first at mission time {}; at {} (cell {},{}). Rescan to settle it.",
        100.0 * find.posterior,
        find.positives,
        find.scans,
        hms(find.first_s),
        frame.mgrs(c).unwrap_or_else(|| "(no MGRS)".into()),
        c.x,
        c.y
    );
    let marker = SpotMarker {
        how: "m-f",
        stale_ms: PENDING_STALE_MS,
        argb: PENDING_ARGB,
    };
    spot_marker(ctx, &uid, c, &marker, &callsign, &remarks)
}

/// The area centroid of a closed ring in grid coordinates (its vertex mean if degenerate).
pub(super) fn ring_centroid(ring: &[(f64, f64)]) -> (f64, f64) {
    let (mut a2, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for pair in ring.windows(2) {
        let ((x0, y0), (x1, y1)) = (pair[0], pair[1]);
        let cross = x0 * y1 - x1 * y0;
        a2 += cross;
        cx += (x0 + x1) * cross;
        cy += (y0 + y1) * cross;
    }
    if a2.abs() > 1e-12 {
        (cx / (3.0 * a2), cy / (3.0 * a2))
    } else if ring.is_empty() {
        (0.0, 0.0)
    } else {
        let n = ring.len() as f64;
        let (sx, sy) = ring
            .iter()
            .fold((0.0, 0.0), |(sx, sy), &(x, y)| (sx + x, sy + y));
        (sx / n, sy / n)
    }
}

/// One polygon of an agent's sector as a closed CoT shape (`u-d-f`): `ring` is its outer
/// boundary in grid coordinates (closed or not; the event always repeats the first vertex),
/// `k` its index among the sector's polygons. Outline and fill take the agent's team colour;
/// the label and remarks carry POA, POD and POS.
pub fn sector_event(
    ctx: &EventContext<'_>,
    sector: &SectorSummary,
    k: usize,
    ring: &[(f64, f64)],
) -> Result<String, CotError> {
    let frame = ctx.frame;
    let mut ring = ring.to_vec();
    if let (Some(&first), Some(&last)) = (ring.first(), ring.last())
        && first != last
    {
        ring.push(first);
    }
    let (cx, cy) = ring_centroid(&ring);
    let uid = sector_uid(ctx.scenario, sector.agent, k);
    let team = team_colour(sector.agent);
    let stroke = argb_value(team.argb);
    let fill = argb_value((team.argb & 0x00FF_FFFF) | (FILL_ALPHA << 24));
    let owner = match sector.kind {
        Some(kind) => format!(
            "{} ({})",
            agent_callsign(ctx.scenario, kind, sector.agent),
            kind.as_str()
        ),
        None => format!("agent {} (unknown)", sector.agent),
    };
    let callsign = format!("Sector {}-{}", sector.agent, k + 1);
    let pct = |v: f64| format!("{:.1} %", v * 100.0);
    let remarks = format!(
        "Sector of {owner}, part {}: POA {}, POD {}, POS {}; {} cells",
        k + 1,
        pct(sector.poa),
        pct(sector.pod),
        pct(sector.pos),
        sector.cells.len()
    );
    let vertices: Vec<String> = ring
        .iter()
        .map(|&(x, y)| {
            let p = frame.point(x, y);
            format!("{},{}", deg(p.lat), deg(p.lon))
        })
        .collect();
    event(
        &uid,
        "u-d-f",
        // ATAK sends its own drawn shapes as "h-e"; a TAK client treats these the same way.
        "h-e",
        ctx,
        SECTOR_STALE_MS,
        frame.point(cx, cy),
        UNKNOWN,
        |w| {
            for v in &vertices {
                empty(w, "link", &[("point", v)])?;
            }
            empty(w, "strokeColor", &[("value", &stroke)])?;
            empty(w, "strokeWeight", &[("value", "3.0")])?;
            empty(w, "fillColor", &[("value", &fill)])?;
            empty(w, "contact", &[("callsign", &callsign)])?;
            text(w, "remarks", &remarks)?;
            empty(w, "labels_on", &[("value", "true")])
        },
    )
}

/// Asks TAK clients to remove an object (`t-x-d-d` naming it, as ATAK does when a user
/// deletes a shape): used when a sector polygon no longer exists.
pub fn delete_event(ctx: &EventContext<'_>, uid: &str) -> Result<String, CotError> {
    let own = format!("{uid}-delete");
    event(
        &own,
        "t-x-d-d",
        "h-g-i-g-o",
        ctx,
        // Deletion is immediate; the event itself need not live long.
        20_000,
        LatLonDeg { lat: 0.0, lon: 0.0 },
        UNKNOWN,
        |w| {
            empty(
                w,
                "link",
                &[("uid", uid), ("relation", "none"), ("type", "none")],
            )?;
            empty(w, "__forcedelete", &[])
        },
    )
}
