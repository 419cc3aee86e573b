//! Tests of the CoT stream: builders against TAK's schema, the planner's choices, both senders.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use quick_xml::events::{BytesStart, Event};
use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;
use xface_protocol::picture::belief::PriorModel;
use xface_protocol::picture::grid::{Cell, Dims};
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::{AgentKind, Geo, ScenarioFile};
use xface_protocol::wire::{AgentStatus, Confirmation};

use super::event::*;
use super::planner::*;
use super::stream::*;
use super::target::*;
use crate::metrics::Metrics;
use crate::operation::board::{Mission, MissionConfig, TrackPoint};
use crate::operation::exchange::{AgentReport, Joining, Scan};
use crate::operation::federation::{FedConfig, Federation};
use crate::operation::state::{Core, Shared, now_ms};
use crate::outputs::geo::{CellMgrs, GeoFrame};
use crate::outputs::view::{MissionView, SectorSummary};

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
        position_stale: None,
        position_accuracy_m: None,
        position_age_s: None,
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
    let polygons = crate::outputs::outline::outline(&cells);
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
    let req = Joining {
        kind,
        position: Cell::new(0, 0),
        battery: 1.0,
    };
    core.mission.apply_join(id, &req, at_ms);
}

fn report(core: &mut Core, id: u32, seq: u64, pos: Cell, scans: &[(Cell, bool)], at: u64) {
    let req = AgentReport {
        seq,
        step: seq,
        position: pos,
        battery: 0.9,
        scans: scans
            .iter()
            .map(|&(cell, detected)| Scan { cell, detected })
            .collect(),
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

/// A person's verdict turns the find's marker (same uid) green or grey, with who and when.
#[test]
fn verdicts_recolour_the_finds_marker_on_tak() {
    use crate::operation::exchange::{Actor, Verdict, VerdictOrder};
    let (mut core, frame) = core();
    let t0 = NOW;
    join(&mut core, 1, AgentKind::Responder, t0);
    let (a, b) = (Cell::new(1, 1), Cell::new(2, 2));
    report(
        &mut core,
        1,
        1,
        Cell::new(1, 0),
        &[(a, true), (b, true)],
        t0 + 100,
    );
    let mut planner = Planner::new(frame, "cot".into(), Duration::from_secs(2));
    planner.plan(&MissionView::capture(&core, "cot", t0 + 200), false);
    for (cell, verdict) in [(a, Verdict::Verified), (b, Verdict::Rejected)] {
        let order = VerdictOrder {
            cell,
            verdict,
            by: Actor::Commander,
            note: "dog team".into(),
        };
        core.mission.apply_verdict(&order, t0 + 300).unwrap();
    }
    let sent = planner.plan(&MissionView::capture(&core, "cot", t0 + 400), false);
    let markers: Vec<Node> = sent
        .iter()
        .map(|x| parse(x))
        .filter(|e| e.attr("type") == "b-m-p-s-m")
        .collect();
    assert_eq!(markers.len(), 2, "{sent:?}");
    let by_uid = |uid: &str| markers.iter().find(|m| m.attr("uid") == uid).unwrap();
    let verified = by_uid("xface-cot-survivor-1-1");
    assert_eq!(verified.attr("how"), "h-e");
    let remarks = verified.child("detail").child("remarks").text.clone();
    assert!(
        remarks.contains("VERIFIED")
            && remarks.contains("by commander")
            && remarks.contains("dog team"),
        "{remarks}"
    );
    let rejected = by_uid("xface-cot-survivor-2-2");
    assert!(
        rejected
            .child("detail")
            .child("remarks")
            .text
            .contains("REJECTED")
    );
    // Sent once: nothing more until the refresh.
    let later = planner.plan(&MissionView::capture(&core, "cot", t0 + 500), false);
    assert!(
        !types(&later).contains(&"b-m-p-s-m".to_owned()),
        "{later:?}"
    );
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
    let target = CotTarget::parse(&format!("tcp://{}", listener.local_addr().unwrap())).unwrap();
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
