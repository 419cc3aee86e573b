//! The mission picture as a Cursor-on-Target (CoT) stream, for TAK servers and clients
//! (`--cot-url tcp://HOST:PORT|udp://HOST:PORT`, needs the scenario's `[geo]`).
//!
//! Three layers, each testable alone:
//!
//! - pure builders ([`agent_event`], [`survivor_event`], [`sector_event`], [`delete_event`])
//!   that turn one piece of a [`MissionView`] into one CoT 2.0 `<event>` (XML written and
//!   escaped by `quick-xml`);
//! - a planner that decides, per captured view, what is worth sending: agents that changed
//!   (or every [`AGENT_REFRESH_MS`] anyway, so a TAK map never shows a live agent stale),
//!   newly confirmed survivors (and all of them every [`SURVIVOR_REFRESH_MS`], for late
//!   joiners), sectors that changed (or every [`SECTOR_REFRESH_MS`]), and deletions of
//!   sector polygons that no longer exist;
//! - the stream ([`spawn`]): a producer that captures the view every period under the state
//!   lock (briefly, never across an await) and puts events in a bounded queue with
//!   `try_send`, and a sender that owns the link. The report path never waits on TAK: a full
//!   queue drops events (counted in `cot_dropped`) and the next refresh carries the picture
//!   again, since every event is a complete, idempotent description of its object.
//!
//! The TCP sender reconnects with exponential backoff (0.5 s doubling to 30 s, reset once a
//! connection has carried an event) and logs one warning per outage, not per event. The UDP
//! sender sends each event as one datagram; it never joins or picks a multicast group by
//! itself (a multicast address given in the URL is the operator's choice).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use geographiclib_rs::{Geodesic, InverseGeodesic};
use quick_xml::Writer;
use quick_xml::events::BytesText;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpStream, UdpSocket};
use tokio::sync::mpsc;
use tokio::sync::mpsc::error::TrySendError;
use tokio::task::JoinHandle;
use xface_protocol::grid::Cell;
use xface_protocol::scenario::AgentKind;
use xface_protocol::wire::{AgentStatus, Confirmation, Find, FindState};

use crate::geo::{GeoFrame, LatLonDeg};
use crate::metrics::Metrics;
use crate::mission::TrackPoint;
use crate::state::{Shared, now_ms};
use crate::view::{MissionView, SectorSummary};

/// CoT's value for an unknown height or error ("9999999.0" in every TAK tool).
pub const UNKNOWN: f64 = 9_999_999.0;
/// Events waiting for the link; past this the producer drops rather than waits.
pub const QUEUE_CAPACITY: usize = 512;
/// A live agent is sent at least this often even when nothing changed.
pub const AGENT_REFRESH_MS: u64 = 10_000;
/// Every confirmed survivor is sent again this often, so late joiners see them all.
pub const SURVIVOR_REFRESH_MS: u64 = 60_000;
/// Every sector is sent again this often.
pub const SECTOR_REFRESH_MS: u64 = 60_000;
/// Sectors are re-allocated every few seconds; 5 min keeps a map readable through a link
/// outage without showing a long-gone allocation for long.
pub const SECTOR_STALE_MS: u64 = 5 * 60_000;
/// A find stays on the map for a day: it matters long after it was reported.
pub const SURVIVOR_STALE_MS: u64 = 24 * 3_600_000;
/// An agent goes stale after three missed sends, but never sooner than this.
pub const AGENT_MIN_STALE_MS: u64 = 30_000;

const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// A TAK server that stops reading must not hold the queue forever.
const WRITE_TIMEOUT: Duration = Duration::from_secs(10);
const MIN_BACKOFF: Duration = Duration::from_millis(500);
const MAX_BACKOFF: Duration = Duration::from_secs(30);

/// Why a CoT URL was refused, or an event could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CotError {
    #[error("`{0}` is not a CoT URL: expected tcp://HOST:PORT or udp://HOST:PORT")]
    Scheme(String),
    #[error("`{0}` has no host: expected tcp://HOST:PORT or udp://HOST:PORT")]
    Host(String),
    #[error("`{url}` has a bad port: {reason}")]
    Port { url: String, reason: String },
    #[error("`{0}` has more than HOST:PORT (no user, path, query or fragment)")]
    Extra(String),
    /// Writing to memory does not fail, but the XML writer's API is fallible.
    #[error("writing CoT XML: {0}")]
    Xml(#[from] io::Error),
}

/// How events travel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transport {
    /// A stream of events to a TAK server (plain TCP, 8087 by convention).
    Tcp,
    /// One datagram per event.
    Udp,
}

/// Where the stream goes: `tcp://HOST:PORT` or `udp://HOST:PORT`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CotTarget {
    pub transport: Transport,
    /// A name or an address (IPv6 without its brackets); resolved at each connect.
    pub host: String,
    pub port: u16,
}

impl CotTarget {
    /// Parses `tcp://HOST:PORT` or `udp://HOST:PORT` (IPv6 as `[::1]`).
    pub fn parse(url: &str) -> Result<Self, CotError> {
        let url = url.trim();
        let (scheme, rest) = url
            .split_once("://")
            .ok_or_else(|| CotError::Scheme(url.to_owned()))?;
        let transport = match scheme.to_ascii_lowercase().as_str() {
            "tcp" => Transport::Tcp,
            "udp" => Transport::Udp,
            _ => return Err(CotError::Scheme(url.to_owned())),
        };
        // A trailing slash is what people paste; anything else after the port is a mistake.
        let rest = rest.strip_suffix('/').unwrap_or(rest);
        if rest.contains(['/', '?', '#', '@']) || rest.chars().any(char::is_whitespace) {
            return Err(CotError::Extra(url.to_owned()));
        }
        let (host, port) = rest.rsplit_once(':').ok_or_else(|| CotError::Port {
            url: url.to_owned(),
            reason: "missing (`:PORT`)".into(),
        })?;
        let host = match host.strip_prefix('[') {
            Some(h) => h
                .strip_suffix(']')
                .ok_or_else(|| CotError::Host(url.to_owned()))?,
            // An unbracketed colon leaves the port ambiguous (IPv6 needs brackets).
            None if host.contains(':') => return Err(CotError::Host(url.to_owned())),
            None => host,
        };
        if host.is_empty() || host.contains(['[', ']']) {
            return Err(CotError::Host(url.to_owned()));
        }
        let port: u16 = port.parse().map_err(|e| CotError::Port {
            url: url.to_owned(),
            reason: format!("`{port}`: {e}"),
        })?;
        if port == 0 {
            return Err(CotError::Port {
                url: url.to_owned(),
                reason: "0 is not a destination port".into(),
            });
        }
        Ok(Self {
            transport,
            host: host.to_owned(),
            port,
        })
    }
}

impl fmt::Display for CotTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = match self.transport {
            Transport::Tcp => "tcp",
            Transport::Udp => "udp",
        };
        if self.host.contains(':') {
            write!(f, "{scheme}://[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}://{}:{}", self.host, self.port)
        }
    }
}

impl std::str::FromStr for CotTarget {
    type Err = CotError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

// ---------------------------------------------------------------------------------------
// Time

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
fn hms(t_s: f64) -> String {
    let t = if t_s.is_finite() { t_s.max(0.0) } else { 0.0 } as u64;
    format!("{:02}:{:02}:{:02}", t / 3600, t / 60 % 60, t % 60)
}

// ---------------------------------------------------------------------------------------
// Builders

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
fn uid_part(s: &str) -> String {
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
const TEAM_COLOURS: [TeamColour; 14] = [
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
fn argb_value(argb: u32) -> String {
    (argb as i32).to_string()
}

/// Red, for survivor markers (ATAK's spot-map red).
const SURVIVOR_ARGB: u32 = 0xFFFF_0000;
/// Sector fills are translucent so the map shows through.
const FILL_ALPHA: u32 = 0x40;

fn deg(v: f64) -> String {
    // 7 decimals is about 1 cm: finer than any cell, coarser than noise.
    format!("{v:.7}")
}

fn metres(v: f64) -> String {
    format!("{v:.1}")
}

/// The circular error of a cell position: the agent is somewhere in the cell, so the radius
/// that surely holds it is half the cell's diagonal.
fn cell_ce(frame: &GeoFrame) -> f64 {
    frame.cell_m() * std::f64::consts::FRAC_1_SQRT_2
}

type Xml = Writer<Vec<u8>>;

/// Writes the `<event>` envelope and `<point>`, then lets `detail` fill `<detail>`.
// Each argument is one attribute of the envelope; a struct for them would only be unpacked.
#[allow(clippy::too_many_arguments)]
fn event(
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

fn empty(w: &mut Xml, name: &str, attrs: &[(&str, &str)]) -> io::Result<()> {
    w.create_element(name)
        .with_attributes(attrs.iter().copied())
        .write_empty()?;
    Ok(())
}

fn text(w: &mut Xml, name: &str, body: &str) -> io::Result<()> {
    w.create_element(name)
        .write_text_content(BytesText::new(body))?;
    Ok(())
}

/// Course (degrees true) and speed (m/s) over the agent's last move, if it has moved.
fn course_speed(frame: &GeoFrame, track: &[TrackPoint]) -> Option<(f64, f64)> {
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
/// `confirmed_ms` is the wall time of the confirmation ([`MissionView::wall_ms`]).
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
        "Survivor {number} confirmed {} (mission time {}) by {finders} at {} (cell {},{})",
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
struct SpotMarker {
    how: &'static str,
    stale_ms: u64,
    argb: u32,
}

/// A find's spot marker at `cell`'s centre: callsign, colour, icon and remarks.
fn spot_marker(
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

/// A pending find's posterior moves by this much (per mille) before it is sent again.
const PENDING_RESEND_PERMILLE: i64 = 50;
/// Pending finds: amber, short-lived (an update or a delete follows while the core streams).
const PENDING_ARGB: u32 = 0xFFFF_A000;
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
fn ring_centroid(ring: &[(f64, f64)]) -> (f64, f64) {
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

// ---------------------------------------------------------------------------------------
// Planner

/// What makes an agent's event worth sending again before its refresh.
#[derive(Clone, Debug, PartialEq)]
struct AgentPrint {
    kind: AgentKind,
    position: Cell,
    battery_pct: u8,
    active: bool,
    target: Option<Cell>,
    sector_size: usize,
}

impl AgentPrint {
    fn of(a: &AgentStatus) -> Self {
        Self {
            kind: a.kind,
            position: a.position,
            battery_pct: (a.battery.clamp(0.0, 1.0) * 100.0).round() as u8,
            active: a.active,
            target: a.next_target,
            sector_size: a.sector_size,
        }
    }
}

/// A sector as last sent: its cells (to reuse the outline while they stay the same), its
/// rings, the figures as shown, and when.
struct SectorSent {
    cells: Vec<Cell>,
    rings: Vec<Vec<(f64, f64)>>,
    figures: (i64, i64, i64),
    sent_ms: u64,
}

/// Decides what each captured view adds to the stream (module docs).
pub struct Planner {
    frame: GeoFrame,
    scenario: Arc<str>,
    agent_stale_ms: u64,
    agents: HashMap<u32, (AgentPrint, u64)>,
    survivors: BTreeSet<Cell>,
    survivors_all_ms: Option<u64>,
    /// Pending finds on TAK maps, with the posterior (per mille) last sent.
    pending: BTreeMap<Cell, i64>,
    sectors: BTreeMap<u32, SectorSent>,
}

impl Planner {
    pub fn new(frame: GeoFrame, scenario: Arc<str>, period: Duration) -> Self {
        let three = u64::try_from(period.as_millis().saturating_mul(3)).unwrap_or(u64::MAX);
        Self {
            frame,
            scenario,
            agent_stale_ms: three.max(AGENT_MIN_STALE_MS),
            agents: HashMap::new(),
            survivors: BTreeSet::new(),
            survivors_all_ms: None,
            pending: BTreeMap::new(),
            sectors: BTreeMap::new(),
        }
    }

    /// The events one view adds; `resync` (a new connection) sends everything.
    pub fn plan(&mut self, view: &MissionView, resync: bool) -> Vec<String> {
        let now = view.captured_ms;
        let mut out = Vec::new();
        let scenario = Arc::clone(&self.scenario);
        let ctx = EventContext {
            frame: &self.frame,
            scenario: &scenario,
            now_ms: now,
        };
        // A builder only fails on a writer error, which memory never gives; skip, not stop.
        let mut push = |r: Result<String, CotError>| match r {
            Ok(e) => out.push(e),
            Err(e) => tracing::debug!(error = %e, "CoT event not built"),
        };
        let no_track = Vec::new();
        for a in &view.status.agents {
            let print = AgentPrint::of(a);
            let due = match self.agents.get(&a.id) {
                None => true,
                Some((p, sent)) => {
                    *p != print
                        // A lost agent is left to go stale on TAK maps: that is what stale
                        // means there.
                        || (a.active && now.saturating_sub(*sent) >= AGENT_REFRESH_MS)
                }
            };
            if due || resync {
                let track = view.tracks.get(&a.id).unwrap_or(&no_track);
                push(agent_event(&ctx, a, track, self.agent_stale_ms));
                self.agents.insert(a.id, (print, now));
            }
        }
        let all_survivors = resync
            || self
                .survivors_all_ms
                .is_none_or(|t| now.saturating_sub(t) >= SURVIVOR_REFRESH_MS);
        if all_survivors {
            self.survivors_all_ms = Some(now);
        }
        for (i, c) in view.coverage.confirmations.iter().enumerate() {
            if all_survivors || !self.survivors.contains(&c.cell) {
                push(survivor_event(&ctx, i + 1, c, view.wall_ms(c.time_s)));
                self.survivors.insert(c.cell);
                // The find's marker (same uid) turns from pending to confirmed.
                self.pending.remove(&c.cell);
            }
        }
        // Pending finds: sent when new or when their posterior moved by 5 points, deleted
        // once dismissed (a confirmation replaces the marker itself).
        let mut still_pending = BTreeSet::new();
        for f in &view.status.finds {
            if f.state != FindState::Pending || self.survivors.contains(&f.cell) {
                continue;
            }
            still_pending.insert(f.cell);
            let permille = (f.posterior * 1000.0).round() as i64;
            let due = resync
                || self
                    .pending
                    .get(&f.cell)
                    .is_none_or(|&sent| (sent - permille).abs() >= PENDING_RESEND_PERMILLE);
            if due {
                push(pending_event(&ctx, f));
                self.pending.insert(f.cell, permille);
            }
        }
        let dismissed: Vec<Cell> = self
            .pending
            .keys()
            .filter(|c| !still_pending.contains(c))
            .copied()
            .collect();
        for c in dismissed {
            // Never a survivor's: a confirmation took its cell out of `pending` above.
            self.pending.remove(&c);
            push(delete_event(&ctx, &survivor_uid(&scenario, c)));
        }
        let sectors = view.sectors();
        let owners: BTreeSet<u32> = sectors.iter().map(|s| s.agent).collect();
        for s in &sectors {
            let figures = (
                (s.poa * 1000.0).round() as i64,
                (s.pod * 1000.0).round() as i64,
                (s.pos * 1000.0).round() as i64,
            );
            let old = self.sectors.get(&s.agent);
            let same_cells = old.is_some_and(|o| o.cells == s.cells);
            let due = resync
                || !same_cells
                || old.is_some_and(|o| {
                    o.figures != figures || now.saturating_sub(o.sent_ms) >= SECTOR_REFRESH_MS
                });
            if !due {
                continue;
            }
            let rings: Vec<Vec<(f64, f64)>> = match old {
                Some(o) if same_cells => o.rings.clone(),
                _ => crate::outline::outline(&s.cells)
                    .into_iter()
                    .map(|p| p.outer)
                    .filter(|r| r.len() >= 3)
                    .collect(),
            };
            for (k, ring) in rings.iter().enumerate() {
                push(sector_event(&ctx, s, k, ring));
            }
            let before = old.map_or(0, |o| o.rings.len());
            for k in rings.len()..before {
                push(delete_event(&ctx, &sector_uid(&scenario, s.agent, k)));
            }
            self.sectors.insert(
                s.agent,
                SectorSent {
                    cells: s.cells.clone(),
                    rings,
                    figures,
                    sent_ms: now,
                },
            );
        }
        let gone: Vec<u32> = self
            .sectors
            .keys()
            .copied()
            .filter(|a| !owners.contains(a))
            .collect();
        for agent in gone {
            if let Some(old) = self.sectors.remove(&agent) {
                for k in 0..old.rings.len() {
                    push(delete_event(&ctx, &sector_uid(&scenario, agent, k)));
                }
            }
        }
        out
    }
}

// ---------------------------------------------------------------------------------------
// The stream

/// Puts events in the queue without waiting: a full queue drops (counted in `cot_dropped`).
/// Returns `false` once the sender is gone. Each event is followed by a newline, which TAK
/// servers accept between events and which keeps a captured stream readable.
pub fn enqueue(tx: &mpsc::Sender<Vec<u8>>, events: Vec<String>, metrics: &Metrics) -> bool {
    for e in events {
        let mut bytes = e.into_bytes();
        bytes.push(b'\n');
        match tx.try_send(bytes) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                metrics.cot_dropped.inc();
            }
            Err(TrySendError::Closed(_)) => return false,
        }
    }
    true
}

/// The running stream; dropping it stops both tasks.
pub struct CotStream {
    producer: JoinHandle<()>,
    sender: JoinHandle<()>,
}

impl CotStream {
    /// Stops the stream (events still queued are not sent).
    pub fn abort(&self) {
        self.producer.abort();
        self.sender.abort();
    }
}

impl Drop for CotStream {
    fn drop(&mut self) {
        self.abort();
    }
}

/// Starts the stream: every `period` a view of `shared` becomes events for `target`.
pub fn spawn(
    target: CotTarget,
    shared: Arc<Shared>,
    frame: GeoFrame,
    scenario_name: Arc<str>,
    period: Duration,
) -> CotStream {
    let (tx, rx) = mpsc::channel(QUEUE_CAPACITY);
    let resync = Arc::new(AtomicBool::new(false));
    let sender = spawn_sender(target, rx, Arc::clone(&shared), Arc::clone(&resync));
    let producer = tokio::spawn(async move {
        let mut planner = Planner::new(frame, Arc::clone(&scenario_name), period);
        let mut every = tokio::time::interval(period.max(Duration::from_millis(10)));
        every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            every.tick().await;
            // The lock is held for the copy only; the guard is gone before any await.
            let view = {
                let core = shared.lock();
                MissionView::capture(&core, &scenario_name, now_ms())
            };
            let events = planner.plan(&view, resync.swap(false, Ordering::AcqRel));
            if !enqueue(&tx, events, &shared.metrics) {
                break;
            }
        }
    });
    CotStream { producer, sender }
}

/// Starts the task that owns the link: it takes events from `rx` and counts `cot_sent`,
/// `cot_dropped` and `cot_connects` in `shared`'s metrics; it sets `resync` on each new TCP
/// connection so the producer sends the whole picture to it.
pub fn spawn_sender(
    target: CotTarget,
    rx: mpsc::Receiver<Vec<u8>>,
    shared: Arc<Shared>,
    resync: Arc<AtomicBool>,
) -> JoinHandle<()> {
    tokio::spawn(async move {
        let metrics = &shared.metrics;
        match target.transport {
            Transport::Tcp => tcp_sender(&target, rx, metrics, &resync).await,
            Transport::Udp => udp_sender(&target, rx, metrics).await,
        }
    })
}

/// Waits `pause` while the link is down, dropping (and counting) what arrives meanwhile so
/// the queue holds fresh events when it is back. `false` once the producer is gone.
async fn drain_for(rx: &mut mpsc::Receiver<Vec<u8>>, pause: Duration, metrics: &Metrics) -> bool {
    let until = tokio::time::Instant::now() + pause;
    loop {
        tokio::select! {
            () = tokio::time::sleep_until(until) => return true,
            e = rx.recv() => match e {
                Some(_) => {
                    metrics.cot_dropped.inc();
                }
                None => return false,
            },
        }
    }
}

/// Logs the first failure of an outage at warn and the rest at debug.
struct Outage {
    target: String,
    down: bool,
}

impl Outage {
    fn fail(&mut self, why: &str) {
        if self.down {
            tracing::debug!(target = %self.target, reason = why, "CoT link still down");
        } else {
            tracing::warn!(
                target = %self.target,
                reason = why,
                "CoT link down; events are dropped until it is back (retrying)"
            );
            self.down = true;
        }
    }

    fn up(&mut self) {
        if self.down {
            tracing::info!(target = %self.target, "CoT link back");
        } else {
            tracing::info!(target = %self.target, "CoT link up");
        }
        self.down = false;
    }
}

async fn tcp_sender(
    target: &CotTarget,
    mut rx: mpsc::Receiver<Vec<u8>>,
    metrics: &Metrics,
    resync: &AtomicBool,
) {
    let mut backoff = MIN_BACKOFF;
    let mut outage = Outage {
        target: target.to_string(),
        down: false,
    };
    let mut buf = vec![0u8; 4096];
    loop {
        let connect = TcpStream::connect((target.host.as_str(), target.port));
        let stream = match tokio::time::timeout(CONNECT_TIMEOUT, connect).await {
            Ok(Ok(s)) => Some(s),
            Ok(Err(e)) => {
                outage.fail(&format!("connect: {e}"));
                None
            }
            Err(_) => {
                outage.fail("connect timed out");
                None
            }
        };
        if let Some(stream) = stream {
            metrics.cot_connects.inc();
            outage.up();
            // Events are small and should reach the map now, not with the next one.
            let _ = stream.set_nodelay(true);
            resync.store(true, Ordering::Release);
            let (mut rd, mut wr) = stream.into_split();
            let why = loop {
                tokio::select! {
                    e = rx.recv() => {
                        let Some(e) = e else { return };
                        match tokio::time::timeout(WRITE_TIMEOUT, wr.write_all(&e)).await {
                            Ok(Ok(())) => {
                                metrics.cot_sent.inc();
                                // A connection that carried an event was a good one.
                                backoff = MIN_BACKOFF;
                            }
                            Ok(Err(err)) => {
                                metrics.cot_dropped.inc();
                                break format!("write: {err}");
                            }
                            Err(_) => {
                                metrics.cot_dropped.inc();
                                break "write timed out".to_owned();
                            }
                        }
                    }
                    // Reading notices a closed connection before an event is lost to it;
                    // what a TAK server sends (pings, other clients' events) is not ours.
                    r = rd.read(&mut buf) => match r {
                        Ok(0) => break "closed by the peer".to_owned(),
                        Ok(_) => {}
                        Err(err) => break format!("read: {err}"),
                    },
                }
            };
            outage.fail(&why);
        }
        if !drain_for(&mut rx, backoff, metrics).await {
            return;
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// A socket and the address it sends to, resolved afresh after a failure.
async fn udp_socket(target: &CotTarget) -> io::Result<(UdpSocket, SocketAddr)> {
    let addr = tokio::net::lookup_host((target.host.as_str(), target.port))
        .await?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, "no address"))?;
    let local: SocketAddr = if addr.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        ([0u16; 8], 0).into()
    };
    Ok((UdpSocket::bind(local).await?, addr))
}

async fn udp_sender(target: &CotTarget, mut rx: mpsc::Receiver<Vec<u8>>, metrics: &Metrics) {
    let mut backoff = MIN_BACKOFF;
    let mut outage = Outage {
        target: target.to_string(),
        down: false,
    };
    let mut socket = None;
    loop {
        if socket.is_none() {
            match udp_socket(target).await {
                Ok(s) => socket = Some(s),
                Err(e) => {
                    outage.fail(&format!("resolve/bind: {e}"));
                    if !drain_for(&mut rx, backoff, metrics).await {
                        return;
                    }
                    backoff = (backoff * 2).min(MAX_BACKOFF);
                    continue;
                }
            }
        }
        let Some(e) = rx.recv().await else { return };
        let Some((sock, addr)) = &socket else {
            continue;
        };
        match sock.send_to(&e, addr).await {
            Ok(_) => {
                metrics.cot_sent.inc();
                if outage.down {
                    outage.up();
                }
                backoff = MIN_BACKOFF;
            }
            Err(err) => {
                metrics.cot_dropped.inc();
                outage.fail(&format!("send: {err}"));
                socket = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use std::collections::BTreeMap;

    use quick_xml::events::{BytesStart, Event};
    use tokio::io::AsyncReadExt;
    use tokio::net::TcpListener;
    use xface_protocol::belief::PriorModel;
    use xface_protocol::grid::Dims;
    use xface_protocol::map::Map;
    use xface_protocol::scenario::{Geo, ScenarioFile};
    use xface_protocol::wire::{JoinRequest, ReportRequest, ScanReport};

    use super::*;
    use crate::federation::{FedConfig, Federation};
    use crate::mission::{Mission, MissionConfig};
    use crate::state::Core;

    /// An element read back: name, attributes, children and text.
    #[derive(Debug, Default)]
    struct Node {
        name: String,
        attrs: BTreeMap<String, String>,
        children: Vec<Node>,
        text: String,
    }

    impl Node {
        fn attr(&self, k: &str) -> &str {
            self.attrs
                .get(k)
                .unwrap_or_else(|| panic!("<{}> has no {k}: {self:?}", self.name))
        }

        fn child(&self, name: &str) -> &Node {
            self.children
                .iter()
                .find(|c| c.name == name)
                .unwrap_or_else(|| panic!("<{}> has no <{name}>", self.name))
        }

        fn all(&self, name: &str) -> Vec<&Node> {
            self.children.iter().filter(|c| c.name == name).collect()
        }
    }

    fn node(e: &BytesStart<'_>) -> Node {
        Node {
            name: String::from_utf8(e.name().as_ref().to_vec()).unwrap(),
            attrs: e
                .attributes()
                .map(|a| {
                    let a = a.unwrap();
                    let v = a
                        .normalized_value(quick_xml::XmlVersion::Implicit1_0)
                        .unwrap();
                    (
                        String::from_utf8(a.key.as_ref().to_vec()).unwrap(),
                        v.into_owned(),
                    )
                })
                .collect(),
            ..Node::default()
        }
    }

    /// Parses one event with quick-xml's reader (a strict parse: every tag must close).
    fn parse(xml: &str) -> Node {
        let mut r = quick_xml::Reader::from_str(xml);
        let mut stack = vec![Node::default()];
        loop {
            match r.read_event().unwrap() {
                Event::Start(e) => stack.push(node(&e)),
                Event::Empty(e) => stack.last_mut().unwrap().children.push(node(&e)),
                Event::End(_) => {
                    let n = stack.pop().unwrap();
                    stack.last_mut().unwrap().children.push(n);
                }
                Event::Text(t) => stack
                    .last_mut()
                    .unwrap()
                    .text
                    .push_str(&t.decode().unwrap()),
                Event::GeneralRef(g) => {
                    let entity = format!("&{};", g.decode().unwrap());
                    let ch = quick_xml::escape::unescape(&entity).unwrap().into_owned();
                    stack.last_mut().unwrap().text.push_str(&ch);
                }
                Event::Eof => break,
                _ => {}
            }
        }
        assert_eq!(stack.len(), 1, "unclosed elements in {xml}");
        let mut root = stack.pop().unwrap();
        assert_eq!(root.children.len(), 1, "one event per document: {xml}");
        root.children.remove(0)
    }

    /// Checks the envelope every event needs and returns it.
    fn envelope(xml: &str, kind: &str, how: &str) -> Node {
        let e = parse(xml);
        assert_eq!(e.name, "event");
        assert_eq!(e.attr("version"), "2.0");
        assert_eq!(e.attr("type"), kind);
        assert_eq!(e.attr("how"), how);
        assert!(!e.attr("uid").is_empty());
        for t in ["time", "start", "stale"] {
            let v = e.attr(t);
            assert!(v.len() == 24 && v.ends_with('Z'), "{t}={v}");
        }
        assert!(e.attr("stale") > e.attr("time"));
        let p = e.child("point");
        for a in ["lat", "lon", "hae", "ce", "le"] {
            p.attr(a).parse::<f64>().unwrap();
        }
        assert_eq!(p.attr("hae"), "9999999.0");
        assert_eq!(p.attr("le"), "9999999.0");
        e.child("detail");
        e
    }

    const NOW: u64 = 1_709_164_800_000; // 2024-02-29T00:00:00.000Z

    fn frame() -> GeoFrame {
        GeoFrame::new(
            &Geo {
                origin: [38.2682, 140.8694],
                rotation_deg: 0.0,
            },
            20.0,
            Dims::new(12, 12),
        )
    }

    fn status(id: u32, kind: AgentKind) -> AgentStatus {
        AgentStatus {
            id,
            kind,
            position: Cell::new(3, 4),
            battery: 0.873,
            active: true,
            last_seen_s: 1.25,
            comm_success_rate: 0.98,
            reports: 10,
            scans: 20,
            scans_applied: 20,
            last_seq: 10,
            step: 10,
            sector_size: 30,
            next_target: Some(Cell::new(5, 6)),
        }
    }

    #[test]
    fn times_are_iso8601_utc_with_milliseconds() {
        for (ms, want) in [
            (0, "1970-01-01T00:00:00.000Z"),
            (1_234_567_890_123, "2009-02-13T23:31:30.123Z"),
            (951_782_400_000, "2000-02-29T00:00:00.000Z"),
            (951_868_799_999, "2000-02-29T23:59:59.999Z"),
            (951_868_800_000, "2000-03-01T00:00:00.000Z"),
            (1_709_164_800_000, "2024-02-29T00:00:00.000Z"),
            (1_709_251_199_999, "2024-02-29T23:59:59.999Z"),
            (1_735_689_599_999, "2024-12-31T23:59:59.999Z"),
            (1_735_689_600_000, "2025-01-01T00:00:00.000Z"),
            // 2100 is not a leap year.
            (4_107_542_399_999, "2100-02-28T23:59:59.999Z"),
            (4_107_542_400_000, "2100-03-01T00:00:00.000Z"),
            (253_402_300_799_999, "9999-12-31T23:59:59.999Z"),
            (u64::MAX, "9999-12-31T23:59:59.999Z"),
        ] {
            assert_eq!(iso8601_ms(ms), want, "{ms}");
        }
        // Every day of a leap cycle steps by one day, month and year roll over in order.
        let mut last = iso8601_ms(NOW - 86_400_000 * 800);
        for d in 1..1600u64 {
            let next = iso8601_ms(NOW - 86_400_000 * 800 + d * 86_400_000);
            assert!(next > last, "{last} -> {next}");
            last = next;
        }
        assert_eq!(hms(5025.9), "01:23:45");
        assert_eq!(hms(f64::NAN), "00:00:00");
    }

    #[test]
    fn urls_parse_or_say_what_is_wrong() {
        let t = CotTarget::parse("tcp://127.0.0.1:8087").unwrap();
        assert_eq!(
            (t.transport, t.host.as_str(), t.port),
            (Transport::Tcp, "127.0.0.1", 8087)
        );
        let t = CotTarget::parse("UDP://tak.local:6969/").unwrap();
        assert_eq!(
            (t.transport, t.host.as_str(), t.port),
            (Transport::Udp, "tak.local", 6969)
        );
        let t = CotTarget::parse("tcp://[::1]:8087").unwrap();
        assert_eq!(
            (t.host.as_str(), t.to_string()),
            ("::1", "tcp://[::1]:8087".into())
        );
        for (bad, says) in [
            ("http://h:1", "expected tcp://HOST:PORT"),
            ("127.0.0.1:8087", "expected tcp://HOST:PORT"),
            ("tcp://:8087", "no host"),
            ("tcp://host", "missing"),
            ("tcp://host:", "bad port"),
            ("tcp://host:99999", "bad port"),
            ("tcp://host:0", "0 is not"),
            ("tcp://::1:8087", "no host"),
            ("tcp://host:8087/path", "more than HOST:PORT"),
            ("tcp://user@host:8087", "more than HOST:PORT"),
        ] {
            let e = CotTarget::parse(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
            assert!(!e.contains('\n'));
        }
    }

    #[test]
    fn agents_are_typed_by_kind_with_callsign_team_battery_and_remarks() {
        let f = frame();
        let ctx = EventContext {
            frame: &f,
            scenario: "A&B",
            now_ms: NOW,
        };
        let track = [
            TrackPoint {
                t_s: 100.0,
                cell: Cell::new(3, 3),
            },
            TrackPoint {
                t_s: 120.0,
                cell: Cell::new(3, 4),
            },
        ];
        for (kind, want) in [
            (AgentKind::Responder, "a-f-G-U-C"),
            (AgentKind::Drone, "a-f-A-M-H-Q"),
            (AgentKind::Robot, "a-f-G-E-V-U-R"),
        ] {
            let xml = agent_event(&ctx, &status(7, kind), &track, 30_000).unwrap();
            let e = envelope(&xml, want, "m-g");
            assert_eq!(e.attr("uid"), "xface-A_B-agent-7");
            assert_eq!(e.attr("time"), "2024-02-29T00:00:00.000Z");
            assert_eq!(e.attr("stale"), "2024-02-29T00:00:30.000Z");
            let p = e.child("point");
            let want_p = f.cell_centre(Cell::new(3, 4));
            assert!((p.attr("lat").parse::<f64>().unwrap() - want_p.lat).abs() < 1e-7);
            assert!((p.attr("lon").parse::<f64>().unwrap() - want_p.lon).abs() < 1e-7);
            assert_eq!(p.attr("ce"), "14.1");
            let d = e.child("detail");
            assert_eq!(
                d.child("contact").attr("callsign"),
                format!("XF-A&B-{}-7", kind.as_str())
            );
            let g = d.child("__group");
            assert_eq!((g.attr("name"), g.attr("role")), ("Purple", "Team Member"));
            assert_eq!(d.child("status").attr("battery"), "87");
            let t = d.child("track");
            // One cell south in 20 s: course 180, 1 m/s.
            assert!((t.attr("course").parse::<f64>().unwrap() - 180.0).abs() < 0.1);
            assert!((t.attr("speed").parse::<f64>().unwrap() - 1.0).abs() < 0.01);
            let r = &d.child("remarks").text;
            assert!(r.contains("battery 87 %") && r.contains("link ok"), "{r}");
            let target = f.mgrs(Cell::new(5, 6)).unwrap();
            assert!(r.contains(&format!("next target {target}")), "{r}");
        }
        // Lost, no track, no target, battery out of range: still a valid event.
        let mut lost = status(1, AgentKind::Drone);
        (lost.active, lost.next_target, lost.battery) = (false, None, 7.0);
        let xml = agent_event(&ctx, &lost, &[], 30_000).unwrap();
        let e = envelope(&xml, "a-f-A-M-H-Q", "m-g");
        let d = e.child("detail");
        assert_eq!(d.child("status").attr("battery"), "100");
        assert!(d.all("track").is_empty());
        assert!(d.child("remarks").text.contains("link LOST"));
    }

    #[test]
    fn survivors_are_red_spot_markers_for_a_day() {
        let f = frame();
        let ctx = EventContext {
            frame: &f,
            scenario: "A",
            now_ms: NOW,
        };
        let c = Confirmation {
            cell: Cell::new(2, 9),
            time_s: 5025.0,
            agents: vec![1, 3],
            posterior: 0.999,
        };
        let xml = survivor_event(&ctx, 3, &c, NOW - 60_000).unwrap();
        let e = envelope(&xml, "b-m-p-s-m", "h-e");
        assert_eq!(e.attr("uid"), "xface-A-survivor-2-9");
        assert_eq!(e.attr("stale"), "2024-03-01T00:00:00.000Z");
        let d = e.child("detail");
        assert_eq!(d.child("contact").attr("callsign"), "Survivor 3");
        assert_eq!(d.child("color").attr("argb"), "-65536");
        let r = &d.child("remarks").text;
        assert!(r.contains("2024-02-28T23:59:00.000Z"), "{r}");
        assert!(r.contains("mission time 01:23:45"), "{r}");
        assert!(r.contains("agents 1, 3"), "{r}");
        assert!(r.contains(&f.mgrs(Cell::new(2, 9)).unwrap()), "{r}");
    }

    #[test]
    fn sectors_are_closed_polygons_with_colours_and_search_figures() {
        let f = frame();
        let ctx = EventContext {
            frame: &f,
            scenario: "A",
            now_ms: NOW,
        };
        let cells: Vec<Cell> = (0..3)
            .flat_map(|y| (0..4).map(move |x| Cell::new(x, y)))
            .collect();
        let s = SectorSummary {
            agent: 2,
            kind: Some(AgentKind::Robot),
            cells: cells.clone(),
            poa: 0.25,
            pod: 0.5,
            pos: 0.125,
        };
        let polygons = crate::outline::outline(&cells);
        assert_eq!(polygons.len(), 1);
        let ring = &polygons[0].outer;
        let xml = sector_event(&ctx, &s, 0, ring).unwrap();
        let e = envelope(&xml, "u-d-f", "h-e");
        assert_eq!(e.attr("uid"), "xface-A-sector-2-0");
        assert_eq!(e.attr("stale"), "2024-02-29T00:05:00.000Z");
        let d = e.child("detail");
        let links: Vec<(f64, f64)> = d
            .all("link")
            .iter()
            .map(|l| {
                let (lat, lon) = l.attr("point").split_once(',').unwrap();
                (lat.parse().unwrap(), lon.parse().unwrap())
            })
            .collect();
        // A rectangle: four corners and the first again.
        assert_eq!(links.len(), 5, "{xml}");
        assert_eq!(links.first(), links.last());
        let corner = f.point(-0.5, -0.5);
        assert!(
            links
                .iter()
                .any(|&(la, lo)| (la - corner.lat).abs() < 1e-7 && (lo - corner.lon).abs() < 1e-7)
        );
        // Magenta, opaque outline and translucent fill.
        assert_eq!(d.child("strokeColor").attr("value"), "-65281");
        assert_eq!(
            d.child("fillColor").attr("value"),
            (0x40FF_00FFu32 as i32).to_string()
        );
        assert_eq!(d.child("labels_on").attr("value"), "true");
        let r = &d.child("remarks").text;
        assert!(
            r.contains("POA 25.0 %") && r.contains("POD 50.0 %") && r.contains("POS 12.5 %"),
            "{r}"
        );
        assert!(r.contains("XF-A-robot-2") && r.contains("12 cells"), "{r}");
        // The point is the polygon's centre: grid (1.5, 1).
        let p = e.child("point");
        let c = f.point(1.5, 1.0);
        assert!((p.attr("lat").parse::<f64>().unwrap() - c.lat).abs() < 1e-7);
        // An open ring is closed too.
        let open = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)];
        let xml = sector_event(&ctx, &s, 1, &open).unwrap();
        assert_eq!(parse(&xml).child("detail").all("link").len(), 4);
    }

    #[test]
    fn deletes_name_their_object() {
        let f = frame();
        let ctx = EventContext {
            frame: &f,
            scenario: "A",
            now_ms: NOW,
        };
        let xml = delete_event(&ctx, "xface-A-sector-2-1").unwrap();
        let e = envelope(&xml, "t-x-d-d", "h-g-i-g-o");
        let d = e.child("detail");
        assert_eq!(d.child("link").attr("uid"), "xface-A-sector-2-1");
        d.child("__forcedelete");
    }

    const SCENARIO: &str = r#"
name = "cot"
width = 12
height = 12
hours = 6.0
survivors = 5
detection_prob = 0.8
scan_requirement = 2
confirm_posterior = 0.9
scan_range = 1
obstacle_ratio = 0.0
base = [0, 0]
[agents]
responder = 1
drone = 1
[geo]
origin = [38.2682, 140.8694]
"#;

    fn core() -> (Core, GeoFrame) {
        let scenario = ScenarioFile::parse(SCENARIO, "cot.toml")
            .unwrap()
            .resolve_seeded(1);
        let map = Map::generate(&scenario, 1).unwrap();
        let frame = GeoFrame::new(scenario.geo.as_ref().unwrap(), scenario.cell_m, map.dims);
        let mission = Mission::new(
            scenario,
            map,
            &PriorModel::default(),
            MissionConfig::default(),
        );
        let fed = Federation::new(FedConfig::default(), None).unwrap();
        (Core { mission, fed }, frame)
    }

    fn join(core: &mut Core, id: u32, kind: AgentKind, at_ms: u64) {
        let req = JoinRequest {
            kind,
            position: Cell::new(0, 0),
            battery: 1.0,
            protocol: None,
        };
        core.mission.apply_join(id, &req, at_ms);
    }

    fn report(core: &mut Core, id: u32, seq: u64, pos: Cell, scans: &[(Cell, bool)], at: u64) {
        let req = ReportRequest {
            seq,
            step: seq,
            position: pos,
            battery: 0.9,
            scans: scans
                .iter()
                .map(|&(cell, detected)| ScanReport { cell, detected })
                .collect(),
            known_version: None,
            known_sector: None,
        };
        core.mission.apply_report(id, &req, at).unwrap();
    }

    fn types(events: &[String]) -> Vec<String> {
        events
            .iter()
            .map(|x| parse(x).attr("type").to_owned())
            .collect()
    }

    #[test]
    fn the_planner_sends_changes_refreshes_and_resyncs() {
        let (mut core, frame) = core();
        let t0 = NOW;
        join(&mut core, 1, AgentKind::Responder, t0);
        join(&mut core, 2, AgentKind::Drone, t0);
        core.mission.reallocate(t0);
        let mut planner = Planner::new(frame, "cot".into(), Duration::from_secs(2));
        let first = planner.plan(&MissionView::capture(&core, "cot", t0), false);
        let kinds = types(&first);
        assert!(kinds.contains(&"a-f-G-U-C".to_owned()), "{kinds:?}");
        assert!(kinds.contains(&"a-f-A-M-H-Q".to_owned()), "{kinds:?}");
        let polygons = kinds.iter().filter(|k| *k == "u-d-f").count();
        assert!(polygons >= 2, "{kinds:?}");
        // Nothing changed a second later: nothing to send.
        let again = planner.plan(&MissionView::capture(&core, "cot", t0 + 1000), false);
        assert!(again.is_empty(), "{:?}", types(&again));
        // An agent moves: its event only (its sector's figures are unchanged).
        report(&mut core, 1, 1, Cell::new(1, 0), &[], t0 + 1500);
        let moved = planner.plan(&MissionView::capture(&core, "cot", t0 + 2000), false);
        let uids: Vec<String> = moved
            .iter()
            .map(|x| parse(x).attr("uid").to_owned())
            .collect();
        assert!(uids.contains(&"xface-cot-agent-1".to_owned()), "{uids:?}");
        assert!(!uids.contains(&"xface-cot-agent-2".to_owned()), "{uids:?}");
        // One positive is a pending find: an amber marker under the survivor's uid, "m-f".
        let cell = Cell::new(1, 1);
        report(&mut core, 1, 2, Cell::new(1, 0), &[(cell, true)], t0 + 2500);
        let pending = planner.plan(&MissionView::capture(&core, "cot", t0 + 2550), false);
        let markers: Vec<Node> = pending
            .iter()
            .map(|x| parse(x))
            .filter(|e| e.attr("type") == "b-m-p-s-m")
            .collect();
        assert!(core.mission.finds().iter().any(|f| f.cell == cell));
        assert_eq!(markers.len(), 1, "{pending:?}");
        assert_eq!(markers[0].attr("how"), "m-f");
        assert_eq!(markers[0].attr("uid"), "xface-cot-survivor-1-1");
        // The second positive confirms it: the marker turns into the survivor's, once.
        report(&mut core, 2, 1, Cell::new(0, 1), &[(cell, true)], t0 + 2600);
        assert_eq!(core.mission.confirmations().len(), 1);
        let found = planner.plan(&MissionView::capture(&core, "cot", t0 + 3000), false);
        let markers: Vec<Node> = found
            .iter()
            .map(|x| parse(x))
            .filter(|e| e.attr("type") == "b-m-p-s-m")
            .collect();
        assert_eq!(markers.len(), 1);
        assert_eq!(markers[0].attr("uid"), "xface-cot-survivor-1-1");
        assert_eq!(markers[0].attr("how"), "h-e");
        let later = planner.plan(&MissionView::capture(&core, "cot", t0 + 4000), false);
        assert!(!types(&later).contains(&"b-m-p-s-m".to_owned()));
        // Ten seconds on, the live agents are refreshed; a minute on, survivors and sectors.
        let refresh = types(&planner.plan(&MissionView::capture(&core, "cot", t0 + 14_000), false));
        assert!(
            refresh.iter().filter(|k| k.starts_with("a-f")).count() == 2,
            "{refresh:?}"
        );
        let minute = types(&planner.plan(&MissionView::capture(&core, "cot", t0 + 65_000), false));
        assert!(minute.contains(&"b-m-p-s-m".to_owned()), "{minute:?}");
        assert!(minute.contains(&"u-d-f".to_owned()), "{minute:?}");
        // A new connection gets the whole picture at once.
        let all = types(&planner.plan(&MissionView::capture(&core, "cot", t0 + 65_500), true));
        for k in ["a-f-G-U-C", "a-f-A-M-H-Q", "b-m-p-s-m", "u-d-f"] {
            assert!(all.contains(&k.to_owned()), "{k} missing from {all:?}");
        }
    }

    #[test]
    fn a_sector_that_disappears_is_deleted() {
        let (mut core, frame) = core();
        join(&mut core, 1, AgentKind::Responder, NOW);
        join(&mut core, 2, AgentKind::Drone, NOW);
        core.mission.reallocate(NOW);
        let mut planner = Planner::new(frame, "cot".into(), Duration::from_secs(2));
        let before = planner.plan(&MissionView::capture(&core, "cot", NOW), false);
        assert!(
            before
                .iter()
                .any(|x| parse(x).attr("uid") == "xface-cot-sector-2-0")
        );
        // Agent 2 falls silent past the timeout: its sector goes to agent 1.
        let late = NOW + 120_000;
        report(&mut core, 1, 1, Cell::new(1, 0), &[], late);
        assert_eq!(core.mission.sweep(late), vec![2]);
        core.mission.reallocate(late);
        let after = planner.plan(&MissionView::capture(&core, "cot", late), false);
        let deletes: Vec<String> = after
            .iter()
            .map(|x| parse(x))
            .filter(|e| e.attr("type") == "t-x-d-d")
            .map(|e| e.child("detail").child("link").attr("uid").to_owned())
            .collect();
        assert!(
            deletes.contains(&"xface-cot-sector-2-0".to_owned()),
            "{deletes:?}"
        );
    }

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_waiting() {
        let metrics = Metrics::new();
        let (tx, mut rx) = mpsc::channel(2);
        let events: Vec<String> = (0..5).map(|i| format!("<event n=\"{i}\"/>")).collect();
        let start = std::time::Instant::now();
        assert!(enqueue(&tx, events, &metrics));
        assert!(start.elapsed() < Duration::from_millis(100));
        assert_eq!(metrics.cot_dropped.get(), 3);
        assert_eq!(rx.try_recv().unwrap(), b"<event n=\"0\"/>\n");
        drop(rx);
        assert!(!enqueue(&tx, vec!["<event/>".into()], &metrics));
    }

    /// Reads newline-separated events from a connection until `n` have arrived.
    async fn read_events(conn: &mut TcpStream, n: usize) -> Vec<String> {
        let mut got = String::new();
        let mut buf = [0u8; 4096];
        while got.matches('\n').count() < n {
            let k = tokio::time::timeout(Duration::from_secs(10), conn.read(&mut buf))
                .await
                .expect("events in time")
                .unwrap();
            assert!(k > 0, "closed early");
            got.push_str(std::str::from_utf8(&buf[..k]).unwrap());
        }
        got.lines().map(str::to_owned).collect()
    }

    #[tokio::test]
    async fn tcp_delivers_then_reconnects_after_the_server_goes_away() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let target = CotTarget::parse(&format!("tcp://{addr}")).unwrap();
        let (core, _) = core();
        let shared = Shared::new(core, Metrics::new());
        let (tx, rx) = mpsc::channel(QUEUE_CAPACITY);
        let resync = Arc::new(AtomicBool::new(false));
        let sender = spawn_sender(target, rx, Arc::clone(&shared), Arc::clone(&resync));
        let (mut conn, _) = listener.accept().await.unwrap();
        let events = |tag: &str| -> Vec<String> {
            (0..3)
                .map(|i| format!("<event uid=\"{tag}-{i}\"/>"))
                .collect()
        };
        assert!(enqueue(&tx, events("a"), &shared.metrics));
        let got = read_events(&mut conn, 3).await;
        assert_eq!(got, events("a"));
        assert!(resync.load(Ordering::Acquire));
        // The server goes away, and comes back on the same port.
        drop(conn);
        drop(listener);
        tokio::time::sleep(Duration::from_millis(100)).await;
        let listener = TcpListener::bind(addr).await.unwrap();
        let (mut conn, _) = tokio::time::timeout(Duration::from_secs(10), listener.accept())
            .await
            .expect("reconnected in time")
            .unwrap();
        assert!(enqueue(&tx, events("b"), &shared.metrics));
        let got = read_events(&mut conn, 3).await;
        assert_eq!(got, events("b"));
        let m = &shared.metrics;
        assert_eq!(m.cot_connects.get(), 2);
        assert_eq!(m.cot_sent.get(), 6);
        assert_eq!(m.cot_dropped.get(), 0);
        drop(tx);
        tokio::time::timeout(Duration::from_secs(5), sender)
            .await
            .expect("the sender ends with its queue")
            .unwrap();
    }

    #[tokio::test]
    async fn udp_sends_one_datagram_per_event() {
        let sock = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let target = CotTarget::parse(&format!("udp://{}", sock.local_addr().unwrap())).unwrap();
        let (core, _) = core();
        let shared = Shared::new(core, Metrics::new());
        let (tx, rx) = mpsc::channel(QUEUE_CAPACITY);
        let _sender = spawn_sender(target, rx, Arc::clone(&shared), Arc::default());
        assert!(enqueue(
            &tx,
            vec!["<event a=\"1\"/>".into(), "<event a=\"2\"/>".into()],
            &shared.metrics
        ));
        let mut buf = [0u8; 2048];
        for want in ["<event a=\"1\"/>\n", "<event a=\"2\"/>\n"] {
            let n = tokio::time::timeout(Duration::from_secs(5), sock.recv(&mut buf))
                .await
                .expect("a datagram")
                .unwrap();
            assert_eq!(&buf[..n], want.as_bytes());
        }
        assert_eq!(shared.metrics.cot_sent.get(), 2);
    }

    #[tokio::test]
    async fn a_cot_url_without_geo_is_a_startup_error_naming_the_flag() {
        let dir = tempfile::tempdir().unwrap();
        let scenario = dir.path().join("plain.toml");
        let plain = SCENARIO.split("[geo]").next().unwrap();
        std::fs::write(&scenario, plain).unwrap();
        let mut s = crate::settings::Settings::new(dir.path().join("data"), &scenario);
        s.bind = ([127, 0, 0, 1], 0).into();
        s.cot_url = Some(CotTarget::parse("tcp://127.0.0.1:9").unwrap());
        let Err(e) = crate::Application::build(s).await else {
            panic!("a core started without [geo]");
        };
        let e = e.to_string();
        assert!(
            e.starts_with("--cot-url needs the scenario's [geo] table: "),
            "{e}"
        );
        assert!(e.contains("plain.toml") && !e.contains('\n'), "{e}");
    }

    #[tokio::test]
    async fn the_stream_sends_the_picture_to_a_tcp_listener() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let target =
            CotTarget::parse(&format!("tcp://{}", listener.local_addr().unwrap())).unwrap();
        let (mut core, frame) = core();
        join(&mut core, 1, AgentKind::Responder, now_ms());
        core.mission.reallocate(now_ms());
        let shared = Shared::new(core, Metrics::new());
        let stream = spawn(
            target,
            Arc::clone(&shared),
            frame,
            "cot".into(),
            Duration::from_millis(50),
        );
        let (mut conn, _) = listener.accept().await.unwrap();
        let got = read_events(&mut conn, 2).await;
        let kinds: Vec<String> = got
            .iter()
            .map(|x| parse(x).attr("type").to_owned())
            .collect();
        assert!(kinds.contains(&"a-f-G-U-C".to_owned()), "{kinds:?}");
        stream.abort();
    }
}
